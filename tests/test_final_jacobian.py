"""The final level's Jacobian comes out of the solver state (fitting.solve.final_outputs): it must
be the Jacobian AT the point the solve returns, for every way a solve ends, and the separate
program must run only when no held state is at that point."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lookdev.fitting import solve as S

T = jnp.linspace(0.0, 4.0, 200)
TRUE = jnp.array([2.0, 1.3, 0.3, 0.5])
OBS = TRUE[0] * jnp.exp(-TRUE[1] * T) + TRUE[2] + TRUE[3] * T + 0.01 * jax.random.normal(jax.random.PRNGKey(0), T.shape)
PRIOR = 3e-3


def _data(z, args):
    return z[0] * jnp.exp(-z[1] * T) + z[2] + z[3] * T - OBS


def _residual(z, args):   # the fit's layout: data rows, then the prior rows (residual._residual)
    r = jnp.concatenate([_data(z, args), PRIOR * z])
    return r, {"loss": 0.5 * jnp.sum(r * r)}


def _image(z, args, statics, exp_index):
    return tuple(z[0] * st for st in statics)


@pytest.fixture
def toy(monkeypatch):
    calls = {"jacobian": 0}
    real = S._jacobian

    def counted(z, args):
        calls["jacobian"] += 1
        return real(z, args)

    monkeypatch.setattr(S, "_residual", _residual)
    monkeypatch.setattr(S, "_residual_struct", lambda z, a: jax.eval_shape(_residual, z, a))
    monkeypatch.setattr(S, "_data_residual", _data)
    monkeypatch.setattr(S, "_images", _image)
    monkeypatch.setattr(S, "_jacobian", counted)
    yield calls
    jax.clear_caches()   # the jitted step / image programs traced the toy: no other test may reuse them


@pytest.mark.parametrize("name", ["lm", "gauss-newton"])
@pytest.mark.parametrize("max_steps", [1, 3, 40])
def test_the_held_jacobian_is_the_jacobian_at_the_returned_point(toy, name, max_steps):
    z0 = np.array([1.0, 0.2, 0.0, 0.0], np.float32)
    st = jnp.ones((2, 2, 3), jnp.float32)
    run = S._run_level(name, z0, None, max_steps, None, final=(jnp.asarray(z0), (st,), (-1,)))
    J, r, before, after = run.final
    want = np.asarray(jax.jacfwd(_data)(jnp.asarray(run.z), None))
    np.testing.assert_allclose(J, want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(r, np.asarray(_data(jnp.asarray(run.z), None)), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(after[0], run.z[0] * np.ones((2, 2, 3)), rtol=1e-6)
    np.testing.assert_allclose(before[0], z0[0] * np.ones((2, 2, 3)), rtol=1e-6)
    assert toy["jacobian"] == 0   # a state the steps left sits at the best point: no Jacobian program


def test_without_a_held_state_the_jacobian_has_its_own_program(toy):
    z = jnp.array([1.5, 1.0, 0.2, 0.1])
    J, r, before, after = S.final_outputs(z, None, z, (), ())
    np.testing.assert_allclose(np.asarray(J), np.asarray(jax.jacfwd(_data)(z, None)), rtol=1e-6)
    assert toy["jacobian"] == 1 and before == () and after == ()

"""The fit's Jacobian, built cheaply (issue #14), is still the Jacobian of the renders it fits.

Three shortcuts make a step cheap, and each is checked here against an independent truth:
- the IIR blur has its own JVP rule (``scatter._blur_matrix``: the variance's derivative grid is
  computed once for a batch of tangents): finite differences, forward and reverse;
- a slot with its own grid gets its lobes' pre_tint after the (linear) blur (``model._blurs``),
  and the residual's custom JVP splits the unknowns into what feeds a blur and the rest
  (``residual.feeds_blur``): the values routed to the shader must be the unknowns' own mapping
  (``Unknowns.params_at``), and the Jacobian must equal plain forward mode through the shader
  and central finite differences of the residual.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from lookdev.fitting import fitter
from lookdev.fitting import residual as R
from lookdev.shading import scatter


def test_blur_jvp_matches_finite_differences():
    grid = jax.random.uniform(jax.random.PRNGKey(1), (6, 7, 8, 2), jnp.float32)
    f = lambda g, v: scatter.iir_gaussian_var(g, v)  # noqa: E731
    check_grads(f, (grid, jnp.float32(2.3)), order=1, modes=["fwd", "rev"], eps=1e-2, rtol=2e-2, atol=2e-3)
    # below the identity blend too (var < _MIN_FILTER_VAR)
    check_grads(f, (grid, jnp.float32(0.3)), order=1, modes=["fwd"], eps=1e-2, rtol=2e-2, atol=2e-3)


def test_blur_jvp_batched_is_plain_forward_mode():
    # a batch of tangents in both the grid and the variance, as the fit's jacfwd makes them
    grid = jax.random.uniform(jax.random.PRNGKey(2), (4, 5, 6, 2), jnp.float32)
    w = jax.random.normal(jax.random.PRNGKey(3), (2,) + grid.shape, jnp.float32)

    def through(blur):
        return jax.jacfwd(lambda q: blur(grid * (1.0 + jnp.tensordot(q[1:], w, 1)), 1.5 + q[0]))(jnp.zeros(3))

    fast = through(scatter._blur_matrix)
    plain = through(scatter._blur_matrix_impl)   # autodiff through the three products
    np.testing.assert_allclose(np.asarray(fast), np.asarray(plain), rtol=1e-4, atol=1e-6)
    assert float(jnp.max(jnp.abs(fast[..., 0]))) > 1e-3   # the variance column is not trivially zero


def _args(packet, scale):
    # the board drawn grey, as the benchmarks bind it (references.board_binds)
    plan = fitter.plan_fit(packet, "materials/generic.toml", {"board": "materials/reference-slots/board.toml"})
    levels = fitter.build_levels(plan.packet, plan.scene, plan.fit_photos,
                                 {s: plan.work[s].converted(plan.packet.units) for s in plan.slots},
                                 fitter.level_settings("draft", True), scale, None, {}, plan.keys)
    unk = fitter.make_unknowns(plan, fitter.visible_slots(levels))
    for pl in levels:
        pl.exp_index = unk.exp_index.get(pl.photo.name, -1)
    base = unk.params_at(unk.z0, len(plan.slots))
    args = fitter._make_args(levels, base, unk.vars, len(unk.exp_index), unk.lo, unk.hi, unk.is_log, unk.z0,
                             unk.splits)
    z = unk.z0 + 0.3 * np.random.default_rng(0).standard_normal(unk.z0.shape)
    return unk, args, jnp.asarray(z, jnp.float32), plan


def pl_static_without_bounce(args):
    st = args.photos[0].static
    return st.__class__(**{**{f: getattr(st, f) for f in st.__dataclass_fields__},
                           "groups": tuple(g.__class__(**{**{f: getattr(g, f) for f in g.__dataclass_fields__},
                                                          "bounce_e": None}) for g in st.groups)})


@pytest.fixture(scope="module")
def problem():
    # ketchup on its board: its own grid (the colours skip the blur) and the board's bounce light
    # (which feeds the blurs), two fit photos, at 0.15x to keep the compiles small
    return _args("references/ketchup-dollop", 0.15)


def test_the_groups_put_only_what_feeds_a_blur_first(problem):
    unk, args, z, plan = problem
    first = {unk.vars[i].key for i in args.groups[0]}
    # the distances, and (the board's bounce light feeds the blurs) bounce and diffuse colour;
    # not the lobes' colours: on the slot's own grid they are applied after the blur
    assert first == {"scatter.distance", "scatter2.distance", "diffuse.softening_distance",
                     "bounce.amount", "diffuse.color"}
    assert {"scatter.color", "scatter2.color"} <= {v.key for v in unk.vars}
    assert sorted(args.groups[0] + args.groups[1]) == list(range(len(z)))
    # without the board's light only the distances are left
    assert not R.feeds_blur("diffuse.color", 0, [pl_static_without_bounce(args)])


def test_the_shader_gets_the_unknowns_values(problem):
    unk, args, z, plan = problem
    got = R._params(R._split(z, args), args)
    want = unk.params_at(np.asarray(z), len(plan.slots))
    for k in want:
        np.testing.assert_allclose(np.asarray(got[k]), np.asarray(want[k]), rtol=2e-5, atol=1e-6, err_msg=k)


def test_the_jacobian_is_forward_mode_and_finite_differences(problem):
    unk, args, z, plan = problem
    J = jax.jit(jax.jacfwd(lambda q: R._data_residual(q, args)))(z)
    plain = jax.jit(jax.jacfwd(lambda q: R._data(R._split(q, args), args)))(z)   # no grouping, no J rule
    np.testing.assert_allclose(np.asarray(J), np.asarray(plain), rtol=1e-3, atol=2e-6)
    # central differences of the residual along a distance, a colour and a non-blur key
    res = jax.jit(lambda q: R._data_residual(q, args))
    for key in ("scatter.distance", "scatter.color", "reflection.strength"):
        i = next(i for i, v in enumerate(unk.vars) if v.key == key)
        e = jnp.zeros_like(z).at[i].set(1e-2)
        fd = (res(z + e) - res(z - e)) / 2e-2
        col = J[:, i]
        assert float(jnp.linalg.norm(col)) > 1e-4, key
        err = float(jnp.linalg.norm(fd - col) / jnp.linalg.norm(col))
        assert err < 2e-2, (key, err)


def test_the_solver_init_gets_the_residual_shape_without_tracing_it(problem):
    # solve._init_impl takes the residual's shape from its layout instead of tracing the shade
    # graph: it must be what tracing gives, for the least-squares and the minimiser objective
    from lookdev.fitting import solve as S

    unk, args, z, plan = problem
    assert S._structs(S._residual, z, args) == jax.eval_shape(R._residual, z, args)
    assert S._structs(S._loss_fn, z, args) == jax.eval_shape(S._loss_fn, z, args)


def test_the_jacobian_program_holds_the_shade_graph_once(problem, monkeypatch):
    # one linearize of the residual and a vmap of its linear map per group (issue 14): the primal
    # shade graph is traced once, not once per group (which is what a jacfwd per group costs)
    unk, args, z, plan = problem
    assert len(args.groups) == 2 and all(args.groups)
    calls = []
    data = R._data
    monkeypatch.setattr(R, "_data", lambda zs, a: calls.append(1) or data(zs, a))
    import equinox as eqx

    dyn, static = eqx.partition(args, eqx.is_array)
    jax.make_jaxpr(lambda q, d: R._data_and_jacobian.__wrapped__(R._Same(static), q, d))(z, dyn)
    assert len(calls) == 1

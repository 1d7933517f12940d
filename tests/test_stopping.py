"""The early stop: a least-squares solve ends once its best loss stops improving over a window,
at the loss the full run reaches, and never while it is still improving."""
import jax
import jax.numpy as jnp
import optimistix as optx
import pytest

from lookdev.fitting.solve import STOP_RTOL, STOP_WINDOW
from lookdev.fitting.stopping import WindowStopLeastSquares, stop_step

T = jnp.linspace(0.0, 4.0, 200)
TRUE = jnp.array([2.0, 1.3, 0.3])
OBS = TRUE[0] * jnp.exp(-TRUE[1] * T) + TRUE[2] + 0.01 * jax.random.normal(jax.random.PRNGKey(0), T.shape)


def _residual(z, args):
    r = z[0] * jnp.exp(-z[1] * T) + z[2] - OBS
    return r, {"loss": jnp.sum(r ** 2)}


def _solve(solver, max_steps=80):
    # rtol = atol = 0: the inner solver never stops by itself, so only the window can stop it
    return optx.least_squares(_residual, solver, jnp.array([1.0, 0.2, 0.0]), has_aux=True,
                              max_steps=max_steps, throw=False)


INNER = optx.BestSoFarLeastSquares(optx.LevenbergMarquardt(rtol=0.0, atol=0.0))


def test_stops_early_at_the_full_runs_loss():
    full = _solve(INNER)
    early = _solve(WindowStopLeastSquares(INNER, window=6, loss_rtol=1e-3))
    assert full.result == optx.RESULTS.nonlinear_max_steps_reached and int(full.stats["num_steps"]) == 80
    assert early.result == optx.RESULTS.successful
    assert int(early.stats["num_steps"]) < 30
    assert float(early.aux["loss"]) == pytest.approx(float(full.aux["loss"]), rel=1e-3)
    assert jnp.allclose(early.value, TRUE, atol=0.05)


def test_never_stops_before_the_window_has_passed():
    # any improvement is "too small": it must still take window + 1 steps
    s = _solve(WindowStopLeastSquares(INNER, window=6, loss_rtol=1e9))
    assert int(s.stats["num_steps"]) == 7 and s.result == optx.RESULTS.successful


def test_a_zero_tolerance_waits_for_no_improvement_at_all():
    # a loss that keeps creeping down: 1e-3 stops after one window, 0 only when it stops moving
    creep = [1.0 - 1e-5 * k for k in range(40)] + [1.0 - 1e-5 * 39] * 30
    assert stop_step(creep, 6, 1e-3) == 7
    assert stop_step(creep, 6, 0.0) == 40 + 2 * 6
    loose = _solve(WindowStopLeastSquares(INNER, window=6, loss_rtol=1e-3))
    strict = _solve(WindowStopLeastSquares(INNER, window=6, loss_rtol=0.0))
    assert int(strict.stats["num_steps"]) >= int(loose.stats["num_steps"])
    assert float(strict.aux["loss"]) <= float(loose.aux["loss"])


def test_the_fit_runs_every_step_without_the_window():
    from lookdev.fitting.solve import _make_solver

    assert isinstance(_make_solver("lm"), WindowStopLeastSquares)
    assert not isinstance(_make_solver("lm", stop_rtol=0.0), WindowStopLeastSquares)


@pytest.mark.parametrize("name", ["lm", "gauss-newton", "bfgs"])
def test_the_host_step_loop_is_optimistix_own_solve(name, monkeypatch):
    """The fit drives optimistix's init / step / terminate / postprocess from the host (so its
    compiled programs hold no callback and persist across processes): it must land on exactly
    the point optx.least_squares reaches, in as many steps, tracing its step once."""
    import numpy as np

    from lookdev.fitting import solve as S
    from lookdev.fitting.residual import TRACES

    monkeypatch.setattr(S, "_residual", _residual)   # the test problem above in place of a packet's
    monkeypatch.setattr(S, "_residual_struct", lambda z, a: jax.eval_shape(_residual, z, a))
    solver = S._make_solver(name, stop_rtol=0.0)
    z0 = jnp.array([1.0, 0.2, 0.0])
    ref = optx.least_squares(_residual, solver, z0, has_aux=True, max_steps=30, throw=False)
    before = TRACES["solve"]
    run = S._run_level(name, np.asarray(z0), None, 30, None, stop_rtol=0.0)   # the same solver as ref
    assert TRACES["solve"] - before == 1
    assert run.steps == int(ref.stats["num_steps"]) and run.result == S.result_name(ref.result)
    np.testing.assert_array_equal(run.z, np.asarray(ref.value))
    assert run.loss == pytest.approx(float(ref.aux["loss"]), rel=1e-6)


# The default rule on synthetic loss histories (stop_step replays the solver's own push / flat).
# A history that keeps improving by 1.5x the tolerance over every window must run to the end; one
# that improves by half of it stops as soon as the first window has passed; a plateau reached at
# step 12 stops exactly one window later.

def _geometric(window_drop, n=60):
    # best loss L_k = q^k with (L_{k-W} - L_k) / L_k = q^-W - 1 = window_drop
    q = (1.0 + window_drop) ** (-1.0 / STOP_WINDOW)
    return [float(q ** k) for k in range(n)]


def test_the_default_does_not_stop_while_each_window_improves_by_more_than_the_tolerance():
    assert stop_step(_geometric(1.5 * STOP_RTOL), STOP_WINDOW, STOP_RTOL) is None


def test_the_default_stops_after_one_window_when_each_window_improves_by_less():
    assert stop_step(_geometric(0.5 * STOP_RTOL), STOP_WINDOW, STOP_RTOL) == STOP_WINDOW + 1


def test_the_default_stops_at_the_first_improving_step_after_a_plateau():
    # 10 % a step (far above any tolerance), then 8 rejected steps from step 13 (the best loss
    # stays; inf / NaN losses, failed steps, leave it too): no stop while nothing improves; the
    # first improving step after them (a tiny one, far under the tolerance) stops the solve
    h = [0.9 ** k for k in range(12)] + [0.9 ** 11 * 1.01] * 3 + [float("nan"), float("inf")] + [0.9 ** 10] * 3
    assert stop_step(h, STOP_WINDOW, STOP_RTOL) is None
    assert stop_step(h + [0.9 ** 11 * (1 - 1e-6)], STOP_WINDOW, STOP_RTOL) == len(h) + 1
    # and a plateau that never improves again ends once 2 windows have passed without a gain
    assert stop_step(h + [0.9 ** 10] * 30, STOP_WINDOW, STOP_RTOL) == 11 + 2 * STOP_WINDOW + 1


def test_a_run_of_rejected_steps_longer_than_the_window_does_not_stop_the_solve():
    # Gauss-Newton on the problem above rejects its steps 5-9, then converges: a window of
    # rejections is not convergence
    h = [8.0, 4.0, 2.0, 1.0] + [1.5] * (STOP_WINDOW + 3) + [0.1 * 0.5 ** k for k in range(10)]
    assert stop_step(h, STOP_WINDOW, STOP_RTOL) is None


def test_gauss_newton_converges_through_its_rejected_steps(monkeypatch):
    """The default rule on ``--solver gauss-newton``: it rejects steps 5-9 of this problem; the
    window must wait them out and reach the loss of the run without the rule."""
    import numpy as np

    from lookdev.fitting import solve as S

    monkeypatch.setattr(S, "_residual", _residual)
    monkeypatch.setattr(S, "_residual_struct", lambda z, a: jax.eval_shape(_residual, z, a))
    z0 = np.array([1.0, 0.2, 0.0], np.float32)
    off = S._run_level("gauss-newton", z0, None, 40, None, stop_rtol=0.0)
    on = S._run_level("gauss-newton", z0, None, 40, None)
    assert min(off.losses) < 0.1
    assert min(on.losses) == pytest.approx(min(off.losses), rel=1e-3), (on.steps, on.losses[-1])


def test_the_solver_stops_where_its_replayed_history_says(monkeypatch):
    """The host loop with the default rule stops at the step stop_step finds in the same
    problem's full (rule off) history: the replay and the solver share one rule."""
    import numpy as np

    from lookdev.fitting import solve as S

    monkeypatch.setattr(S, "_residual", _residual)
    monkeypatch.setattr(S, "_residual_struct", lambda z, a: jax.eval_shape(_residual, z, a))
    # LM's own test off (it ends this small problem first), so only the window stops it
    monkeypatch.setattr(S, "RTOL", 0.0)
    monkeypatch.setattr(S, "ATOL", 0.0)
    z0 = np.array([1.0, 0.2, 0.0], np.float32)
    full = S._run_level("lm", z0, None, 60, None, stop_rtol=0.0)
    assert full.steps == 60
    want = stop_step(full.losses, STOP_WINDOW, STOP_RTOL)
    assert want is not None and want < 60
    early = S._run_level("lm", z0, None, 60, None)
    assert early.steps == want and early.losses == full.losses[:want]


# potato-sphere's best loss per step (benchmarks/fit.py at 40 steps, the rule off; 6 decimals):
# its loss falls 8 % between steps 20 and 26 after a slow stretch, then creeps (0.5 % over steps
# 26-40). Window 5 / 1e-3 stops it at 34 (its photos' errors within 0.005 of the 40-step fit);
# the old 6 / 1e-3 never stopped it.
POTATO = [1.011989, 1.011989, 0.648621, 0.412863, 0.271197, 0.147382, 0.128413, 0.11583, 0.106916, 0.106916,
          0.10139, 0.10139, 0.099384, 0.099384, 0.097886, 0.097886, 0.096943, 0.096943, 0.096062, 0.095818,
          0.093303, 0.092209, 0.090531, 0.089993, 0.088556, 0.088334, 0.088225, 0.088198, 0.088128, 0.088128,
          0.088128, 0.08809, 0.08809, 0.088065, 0.087995, 0.087995, 0.087907, 0.087824, 0.087824, 0.08778]


def test_the_default_stops_potato_spheres_recorded_history_at_34_and_the_old_rule_did_not():
    assert stop_step(POTATO, STOP_WINDOW, STOP_RTOL) == 34
    assert stop_step(POTATO, 6, 1e-3) is None

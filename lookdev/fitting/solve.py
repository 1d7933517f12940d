"""One optimistix solve per coarse-to-fine level, jitted once per problem structure."""
from __future__ import annotations

import dataclasses
import math
import threading
import time
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..io.errors import LookdevError
from .residual import TRACES, _Args, _data_residual, _images, _residual


SOLVERS = ("lm", "gauss-newton", "bfgs")


RTOL, ATOL = 1e-3, 1e-6
# Early stop: the best loss of the last STOP_WINDOW steps improved by less than STOP_RTOL of
# itself. Measured on the reference packets (README, Fit quality): no error grew by 0.01.
STOP_WINDOW, STOP_RTOL = 6, 1e-3


def _verbose(**kw) -> None:
    """optimistix ``verbose`` hook (traced inside the solve): forwards the losses to the host."""
    acc = kw["loss_last_accepted_step"][1]
    this = kw["loss_this_step"][1]
    jax.debug.callback(_on_step_host, acc, this)


class StepMonitor:
    """The losses of one solve, step by step, and its live progress callback.

    Each solve makes its own monitor, so two fits in one process never share a log. The
    compiled solve is shared (its verbose hook is one module-level function, or jax would
    compile the solver once per fit), so the hook reaches the monitor of the solve now
    running through ``_ACTIVE``; ``_SOLVE_LOCK`` keeps one solve at a time in the process.
    """

    def __init__(self, on_step: Callable[[int, float, float], None] | None = None):
        self.on_step = on_step
        self.steps: list[tuple[float, float]] = []   # (loss at the accepted point, loss this step)

    def record(self, acc, this) -> None:
        self.steps.append((float(acc), float(this)))
        if self.on_step is not None:
            self.on_step(len(self.steps), float(acc), float(this))

    def best_losses(self) -> list[float]:
        """The loss at the best point so far, per step."""
        out, best = [], math.inf
        for _, this in self.steps:
            if math.isfinite(this):
                best = min(best, this)
            out.append(best)
        return out


_ACTIVE: list[StepMonitor | None] = [None]


_SOLVE_LOCK = threading.Lock()


def _on_step_host(acc, this) -> None:
    m = _ACTIVE[0]
    if m is not None:
        m.record(acc, this)


def _make_solver(name: str, stop_rtol: float = STOP_RTOL):
    """The solver ``name`` as optimistix configuration; least-squares solvers stop early by
    :class:`~lookdev.fitting.stopping.WindowStopLeastSquares` unless ``stop_rtol`` is 0."""
    import lineax as lx
    import optimistix as optx

    from .stopping import WindowStopLeastSquares

    def windowed(s):
        return WindowStopLeastSquares(s, window=STOP_WINDOW, loss_rtol=float(stop_rtol)) if stop_rtol > 0 else s

    # module-level verbose hook + equal fields: equal solvers, so jax's jit cache is reused
    if name == "lm":
        return windowed(optx.BestSoFarLeastSquares(optx.LevenbergMarquardt(rtol=RTOL, atol=ATOL, verbose=_verbose)))
    if name == "gauss-newton":
        return windowed(optx.BestSoFarLeastSquares(optx.GaussNewton(
            rtol=RTOL, atol=ATOL, verbose=_verbose, linear_solver=lx.AutoLinearSolver(well_posed=False))))
    if name == "bfgs":
        return optx.BestSoFarMinimiser(optx.BFGS(rtol=RTOL, atol=ATOL, verbose=_verbose))
    raise LookdevError(f"unknown solver {name!r} ({' | '.join(SOLVERS)})", key="--solver")


def result_name(result) -> str:
    """optimistix RESULTS item -> its name ('successful', 'max_steps_reached', ...)."""
    import optimistix as optx

    for k, v in optx.RESULTS._name_to_item.items():
        if bool(v == result):
            return "max_steps_reached" if k == "nonlinear_max_steps_reached" else k
    return str(result)


def _solve_impl(solver, z0, args, max_steps, final=None):
    """One least-squares solve. ``final = (z_start, statics, exp_index)`` (the last level) also
    returns, from the same compiled program, the data Jacobian and residual at the solution and
    the before/after images of ``statics``: a separate jit of each would trace and compile the
    shading graph again (measured 12 s of a 57 s fit at 160 px)."""
    import optimistix as optx

    TRACES["solve"] += 1
    sol = optx.least_squares(_residual, solver, z0, args, has_aux=True, max_steps=max_steps, throw=False)
    out = (sol.value, sol.result, sol.stats["num_steps"], sol.aux)
    if final is None:
        return out
    z_start, statics, exp_index = final
    J, r = _jacobian_impl(sol.value, args)
    return out + (J, r, _images(z_start, args, statics, exp_index), _images(sol.value, args, statics, exp_index))


_solve = eqx.filter_jit(_solve_impl)


def _jacobian_impl(z, args):
    """Data Jacobian (m, N) in z and the data residual (m,) at z."""
    TRACES["jacobian"] += 1
    return jax.jacfwd(lambda q: _data_residual(q, args))(z), _data_residual(z, args)


_jacobian = eqx.filter_jit(_jacobian_impl)


@dataclasses.dataclass
class _LevelRun:
    z: np.ndarray
    steps: int
    result: str
    losses: list
    loss: float
    traces: int
    seconds: float
    final: tuple | None = None   # (J, r, images before, images after) at z, when asked for


def _run_level(solver_name: str, z0: np.ndarray, args: _Args, max_steps: int,
               on_step: Callable[[int, float, float], None] | None, final=None,
               stop_rtol: float = STOP_RTOL) -> _LevelRun:
    """One optimistix solve (jitted once per problem structure; steps run inside it)."""
    t0 = time.perf_counter()
    solver = _make_solver(solver_name, stop_rtol)
    before = TRACES["solve"]
    monitor = StepMonitor(on_step)
    with _SOLVE_LOCK:
        _ACTIVE[0] = monitor
        try:
            out = _solve(solver, jnp.asarray(z0, jnp.float32), args, int(max_steps), final)
            z, res, steps, aux = out[:4]
            z = np.asarray(z, np.float32)
            extra = None if final is None else tuple(jax.tree_util.tree_map(np.asarray, out[4:]))
        finally:
            _ACTIVE[0] = None
    losses = monitor.best_losses()
    name = result_name(res)
    if not np.all(np.isfinite(z)):   # cannot happen with BestSoFar, but never hand NaN on
        z, name, extra = np.asarray(z0, np.float32), "nonfinite", None
    return _LevelRun(z, int(steps), name, losses, float(aux["loss"]), TRACES["solve"] - before,
                     time.perf_counter() - t0, extra)

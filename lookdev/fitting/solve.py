"""One optimistix solve per coarse-to-fine level: a host loop over one jitted solver step."""
from __future__ import annotations

import concurrent.futures
import dataclasses
import math
import time
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..io.errors import LookdevError
from .residual import TRACES, _Args, _data_residual, _Hold, _images, _residual, _residual_struct


SOLVERS = ("lm", "gauss-newton", "bfgs")


RTOL, ATOL = 1e-3, 1e-6
# Early stop: the best loss of the last STOP_WINDOW steps improved by less than STOP_RTOL of
# itself, at a step that improved it (or after 2 STOP_WINDOW steps without a gain; stopping.flat).
# Measured on the nine reference packets (benchmarks/fit.py; issue 14): 5 / 1e-3 stops
# potato-sphere at 34 steps instead of its 40-step limit and the others at most one step before
# 6 / 1e-3 did (apple-wedge and chicken-ketchup at the same step), no photo's error moving by
# more than 0.05. Every rule (window 3-9, rtol 5e-4 to 5e-3) that stops potato-sphere sooner,
# replayed on their loss histories, stops chicken-cluster by step 26, where its holdout moved
# by 0.07.
STOP_WINDOW, STOP_RTOL = 5, 1e-3


class StepMonitor:
    """The losses of one solve, step by step, and its live progress callback.

    Each solve makes its own monitor, so two fits in one process never share a log. The
    steps are driven from the host (:func:`_run_level`), which records each one here.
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


def _make_solver(name: str, stop_rtol: float = STOP_RTOL):
    """The solver ``name`` as optimistix configuration; least-squares solvers stop early by
    :class:`~lookdev.fitting.stopping.WindowStopLeastSquares` unless ``stop_rtol`` is 0."""
    import lineax as lx
    import optimistix as optx

    from .stopping import WindowStopLeastSquares

    def windowed(s):
        return WindowStopLeastSquares(s, window=STOP_WINDOW, loss_rtol=float(stop_rtol)) if stop_rtol > 0 else s

    # equal fields: equal solvers, so jax's jit cache is reused across fits
    if name == "lm":
        return windowed(optx.BestSoFarLeastSquares(optx.LevenbergMarquardt(rtol=RTOL, atol=ATOL)))
    if name == "gauss-newton":
        return windowed(optx.BestSoFarLeastSquares(optx.GaussNewton(
            rtol=RTOL, atol=ATOL, linear_solver=lx.AutoLinearSolver(well_posed=False))))
    if name == "bfgs":
        return optx.BestSoFarMinimiser(optx.BFGS(rtol=RTOL, atol=ATOL))
    raise LookdevError(f"unknown solver {name!r} ({' | '.join(SOLVERS)})", key="--solver")


def result_name(result) -> str:
    """optimistix RESULTS item -> its name ('successful', 'max_steps_reached', ...)."""
    import optimistix as optx

    for k, v in optx.RESULTS._name_to_item.items():
        if bool(v == result):
            return "max_steps_reached" if k == "nonlinear_max_steps_reached" else k
    return str(result)


# The solve runs as a host loop over one jitted solver step (optimistix's init / step /
# terminate / postprocess, as optx.least_squares runs them inside a while loop). A compiled
# program holding a host callback (progress from inside the loop) gets a new key in JAX's
# persistent compile cache in every process, so it would never be reused; these programs have
# none, and the loop reports each step's loss itself.
_OPTIONS: dict = {}
_TAGS: frozenset = frozenset()


def _loss_fn(z, args):
    """(0.5 sum r^2, aux): the least-squares objective for a minimiser (BFGS)."""
    r, aux = _residual(z, args)
    return 0.5 * jnp.sum(r * r), aux


def _fn_for(solver):
    import optimistix as optx

    return _loss_fn if isinstance(solver, optx.AbstractMinimiser) else _residual


def _structs(fn, z0, args):
    """(f_struct, aux_struct) of ``fn`` at z0, from the residual's layout (residual._residual_struct)
    rather than a trace of the shade graph."""
    f_struct, aux_struct = _residual_struct(z0, args)
    return (jax.ShapeDtypeStruct((), f_struct.dtype), aux_struct) if fn is _loss_fn else (f_struct, aux_struct)


def _init_impl(solver, z0, args):
    fn = _fn_for(solver)
    f_struct, aux_struct = _structs(fn, z0, args)
    return solver.init(fn, z0, args, _OPTIONS, f_struct, aux_struct, _TAGS), jax.tree_util.tree_map(
        lambda s: jnp.zeros(s.shape, s.dtype), aux_struct)


def _step_impl(solver, z, args, state_arrays, state_rest):
    """One solver step and its termination test: (z, the state's arrays, aux of the point
    evaluated, done, result).

    The state goes in and out as its arrays only; its other leaves (closure-converted
    functions, which compare by identity) stay those of ``init``. Returning them would hand
    the next call new objects and compile the step a second time.
    """
    TRACES["solve"] += 1
    fn = _fn_for(solver)
    state = eqx.combine(state_arrays, state_rest.v)
    z, state, aux = solver.step(fn, z, args, _OPTIONS, state, _TAGS)
    done, result = solver.terminate(fn, z, args, _OPTIONS, state, _TAGS)
    return z, eqx.filter(state, eqx.is_array), aux, done, result


def _finish_impl(solver, z, args, state, aux, result):
    """The solver's answer (best point so far and its aux)."""
    z, aux, _ = solver.postprocess(_fn_for(solver), z, aux, args, _OPTIONS, state, _TAGS, result)
    return z, aux


def _state_jacobian_impl(state_arrays, state_rest):
    """The data Jacobian (m, N) and residual (m,) that the last solver step left in its state, at
    its current iterate: Gauss-Newton / LM keep the linearised residual (``f_info``), whose
    custom JVP (residual._data_residual) holds J itself, so materialising it is a small program
    instead of a second compile of the shade graph's Jacobian."""
    state = eqx.combine(state_arrays, state_rest.v)
    info = _f_info(state)
    r = info.residual
    n = info.jac.in_structure().shape[0]
    return info.jac.as_matrix()[:r.shape[0] - n], r[:r.shape[0] - n]


def _best_y(state):
    """BestSoFar's best iterate inside (wrapped) optimistix solver states, or None."""
    while state is not None:
        if hasattr(state, "best_y"):
            return state.best_y
        state = getattr(state, "state", None)
    return None


def _f_info(state):
    """The Gauss-Newton-family ``f_info`` inside (wrapped) optimistix solver states, or None."""
    while state is not None:
        info = getattr(state, "f_info", None)
        if info is not None and hasattr(info, "jac"):
            return info
        state = getattr(state, "state", None)
    return None


def _images_of(z, args, statics, exp_index):
    """Each photo's (h, w, 3) render at z (residual._images: one program per photo structure,
    shared by the before and after images and with ``lookdev render`` / ``report``)."""
    return _images(z, args, tuple(statics), tuple(exp_index))


def final_outputs(z, args, z_start, statics, exp_index, held=(), rest=None, before=None):
    """(J, r, images before, images after) at the solution z: J (m, N) and r (m,) the data
    Jacobian and residual, the images (h, w, 3) per photo of ``statics`` at ``z_start`` and z.
    ``before``: the images at ``z_start`` when already rendered (:func:`_run_level` renders them
    while the solve runs).

    ``held``: (iterate, state arrays) pairs of solver states produced by steps (``rest`` the
    :class:`_Hold` of the states' other leaves); where one's iterate is z, J and r are read
    from its linearised residual (bit-identical to a jacfwd at z: the same custom JVP), else
    they get their own program. Each photo's images are one program run twice.
    """
    for z_it, arrays in held:
        if np.array_equal(np.asarray(z), np.asarray(z_it)) and _f_info(eqx.combine(arrays, rest.v)) is not None:
            J, r = _state_jacobian(arrays, rest)
            break
    else:
        J, r = _jacobian(jnp.asarray(z), args)
    if before is None:
        before = _images_of(jnp.asarray(z_start), args, statics, exp_index)
    return J, r, before, _images_of(jnp.asarray(z), args, statics, exp_index)


_init = eqx.filter_jit(_init_impl)
_step = eqx.filter_jit(_step_impl)
_finish = eqx.filter_jit(_finish_impl)
_state_jacobian = eqx.filter_jit(_state_jacobian_impl)


def _jacobian_impl(z, args):
    """Data Jacobian (m, N) in z and the data residual (m,) at z."""
    TRACES["jacobian"] += 1
    return jax.jacfwd(lambda q: _data_residual(q, args))(z), _data_residual(z, args)


_jacobian = eqx.filter_jit(_jacobian_impl)


# True (the default): the final level's before images render on a thread beside the solve; False:
# after it, with the after images. Measured with fitter.HOLDOUTS_BESIDE_SOLVE (both on / both off),
# `benchmarks/whole.py --rows fit` on potato-sphere, 2 cores, alternating, two rounds: cold 38.9,
# 40.6 s against 46.0, 46.3 s; warm 22.9, 24.0 s against 25.1, 26.4 s; peak 1.55 against 1.40 GB.
# (In-process, before the shaded points were padded, the threads had cost 3 s warm.)
BEFORE_ON_THREAD = True


def _resolved(statics) -> tuple:
    """The StaticPhotos of ``statics``, waiting for those that are futures (holdouts being built)."""
    return tuple(s.result() if isinstance(s, concurrent.futures.Future) else s for s in statics)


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
    """One optimistix solve: a host loop over the jitted step (compiled once per problem
    structure), then, for the final level, the Jacobian and before / after images."""
    import optimistix as optx

    t0 = time.perf_counter()
    before_images = None
    if final is not None:
        # A static may be a future (fitter.build_levels_later: a holdout still being built).
        z_start, statics, exp_index = final
    if final is not None and BEFORE_ON_THREAD:
        # The before images need only the start, so they render on a thread while the solve
        # runs: with an empty compile cache their programs (one per photo structure, as many
        # seconds as the step's own) compile on the second core beside the step's.

        def render_before():
            sts = _resolved(statics)
            return sts, tuple(np.asarray(x) for x in _images_of(jnp.asarray(z_start), args, sts, exp_index))

        pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="lookdev-before")
        before_images = pool.submit(render_before)
        pool.shutdown(wait=False)
    solver = _make_solver(solver_name, stop_rtol)
    traces0 = TRACES["solve"]
    monitor = StepMonitor(on_step)
    z = jnp.asarray(z0, jnp.float32)
    state, aux = _init(solver, z, args)
    state, rest = eqx.partition(state, eqx.is_array)
    rest = _Hold(rest)
    # init leaves some scalars weakly typed, the step returns them strong: one type, one compile
    state = jax.tree_util.tree_map(lambda x: jax.lax.convert_element_type(x, x.dtype), state)
    # a step through an exported program (compile_cache.exported) returns arrays committed to
    # its device: the first step's inputs are committed there too, or the second compiles again
    dflt = jax.config.jax_default_device   # a Device, a platform name or None
    device = dflt if isinstance(dflt, jax.Device) else jax.devices(dflt if isinstance(dflt, str) else None)[0]
    z, state = jax.device_put((z, state), device)
    steps, result, best = 0, optx.RESULTS.nonlinear_max_steps_reached, math.inf
    # (iterate, state arrays) of a state whose f_info (the linearised residual, J inside) is at
    # the best point so far: optimistix's BestSoFar keeps the step's INPUT iterate as best_y, and
    # the state that went into that step holds f_info there (not init's, which holds zeros)
    at_best = None
    while steps < int(max_steps):
        if before_images is not None and before_images.done() and before_images.exception() is not None:
            before_images.result()   # a holdout that could not be built, or its image, stops the fit now
        z_in, state_in = z, state
        z, state, aux, done, res = _step(solver, z, args, state, rest)
        steps += 1
        if steps > 1 and final is not None:
            best_y = _best_y(state)
            if best_y is not None and np.array_equal(np.asarray(best_y), np.asarray(z_in)):
                at_best = (z_in, state_in)
        this = float(aux["loss"])
        best = min(best, this) if math.isfinite(this) else best
        monitor.record(best, this)
        if bool(done):
            result = res
            break
    held = [c for c in (at_best, (z, state) if steps else None) if c is not None]   # the last iterate too
    z, aux = _finish(solver, z, args, eqx.combine(state, rest.v), aux, result)
    z = np.asarray(z, np.float32)
    extra = None
    if final is not None:
        if before_images is not None:
            statics, imgs0 = before_images.result()
        else:
            statics, imgs0 = _resolved(statics), None
        extra = tuple(jax.tree_util.tree_map(np.asarray, final_outputs(z, args, z_start, statics, exp_index,
                                                                         held, rest, imgs0)))
    losses = monitor.best_losses()
    name = result_name(result)
    if not np.all(np.isfinite(z)):   # cannot happen with BestSoFar, but never hand NaN on
        z, name, extra = np.asarray(z0, np.float32), "nonfinite", None
    return _LevelRun(z, int(steps), name, losses, float(aux["loss"]), TRACES["solve"] - traces0,
                     time.perf_counter() - t0, extra)

"""Stop a least-squares solve when it stops paying: the best loss over a window of steps.

A wrapper in optimistix's style (like ``optx.BestSoFarLeastSquares``): a solver is
configuration, so the stopping rule is a solver around the solver.
"""
from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import optimistix as optx
from jaxtyping import Array, PyTree


def push(best: Array, history: Array, stale: Array, loss: Array) -> tuple[Array, Array, Array]:
    """One step of the window's bookkeeping: ``best`` () f32 the best finite loss so far
    (a NaN / inf loss, a failed step, leaves it), ``history`` (window + 1,) f32 the best loss
    after each of the last window + 1 steps, oldest first, ``stale`` () i32 the steps since the
    best loss last improved. Returns the new (best, history, stale)."""
    new = jnp.where(jnp.isfinite(loss), jnp.minimum(best, loss), best)
    stale = jnp.where(new < best, 0, stale + 1).astype(jnp.int32)
    return new, jnp.concatenate([history[1:], new[None]]), stale


def flat(best: Array, history: Array, stale: Array, count: Array, window: int, rtol: float) -> Array:
    """() bool: stop, since the best loss of the last ``window`` steps improved on the best
    loss ``window`` steps ago by at most ``rtol`` of itself (and at least window + 1 steps,
    ``count``, were taken, so the first window never stops the solve on its own), and either
    this step improved the best loss or none of the last 2 ``window`` did (``stale``). A
    shorter run of rejected trial steps (the damping growing; Gauss-Newton rejects steps 5-9
    of tests/test_stopping.py's problem, then converges) is not a plateau."""
    oldest = history[0]
    calm = (count > window) & jnp.isfinite(oldest) & (oldest - best <= rtol * best)
    return calm & ((stale == 0) | (stale >= 2 * window))


def stop_step(losses, window: int, rtol: float) -> int | None:
    """The step (1-based) at which :class:`WindowStopLeastSquares` stops a solve whose steps
    see the losses ``losses`` (a sequence of floats, one per step), by the same :func:`push` /
    :func:`flat` in float32; None if it runs through them all. For tests and for replaying a
    fit's history (fit.json ``losses``) under another window or tolerance."""
    best = jnp.array(jnp.inf, jnp.float32)
    history = jnp.full((window + 1,), jnp.inf, jnp.float32)
    stale = jnp.array(0, jnp.int32)
    for i, x in enumerate(losses, 1):
        best, history, stale = push(best, history, stale, jnp.asarray(x, jnp.float32))
        if bool(flat(best, history, stale, jnp.array(i, jnp.int32), window, rtol)):
            return i
    return None


def _auxmented(fn, y, args):
    out, aux = fn(y, args)
    return out, (out, aux)


class _WindowState(eqx.Module):
    best: Array          # () best loss so far
    history: Array       # (window + 1,) best loss after each of the last window + 1 steps, oldest first
    count: Array         # () i32 steps taken
    stale: Array         # () i32 steps since the best loss last improved
    state: Any           # the wrapped solver's state


class WindowStopLeastSquares(optx.AbstractLeastSquaresSolver):
    """Wraps a least-squares solver; also stops when the best loss of the last ``window``
    steps improved on the one before them by less than ``rtol`` of itself.

    Levenberg-Marquardt's own test (optimistix's Cauchy termination on both the step and the
    loss) rarely fires on a rendered residual: steps keep moving weakly constrained keys while
    the loss is flat. A run of rejected steps (the damping growing) does not stop the solve
    unless it lasts 2 ``window`` steps (:func:`flat`).
    """

    solver: optx.AbstractLeastSquaresSolver
    window: int = eqx.field(static=True, default=6)
    loss_rtol: float = eqx.field(static=True, default=1e-3)

    @property
    def rtol(self):
        return self.solver.rtol

    @property
    def atol(self):
        return self.solver.atol

    @property
    def norm(self):
        return self.solver.norm

    def init(self, fn, y, args, options, f_struct, aux_struct, tags):
        inner = self.solver.init(eqx.Partial(_auxmented, fn), y, args, options, f_struct, (f_struct, aux_struct), tags)
        inf = jnp.array(jnp.inf, jnp.float32)
        return _WindowState(best=inf, history=jnp.full((self.window + 1,), jnp.inf, jnp.float32),
                            count=jnp.array(0, jnp.int32), stale=jnp.array(0, jnp.int32), state=inner)

    def step(self, fn, y, args, options, state, tags):
        new_y, inner, (f, aux) = self.solver.step(eqx.Partial(_auxmented, fn), y, args, options, state.state, tags)
        loss = 0.5 * sum(jnp.sum(jnp.square(x)) for x in _leaves(f))
        best, history, stale = push(state.best, state.history, state.stale, loss)
        return new_y, _WindowState(best=best, history=history, count=state.count + 1, stale=stale, state=inner), aux

    def terminate(self, fn, y, args, options, state, tags):
        done, result = self.solver.terminate(eqx.Partial(_auxmented, fn), y, args, options, state.state, tags)
        stop = flat(state.best, state.history, state.stale, state.count, self.window, self.loss_rtol)
        return done | stop, optx.RESULTS.where(done, result, optx.RESULTS.successful)

    def postprocess(self, fn, y, aux, args, options, state, tags, result):
        y, aux2, stats = self.solver.postprocess(eqx.Partial(_auxmented, fn), y, (None, aux), args, options,
                                                 state.state, tags, result)
        return y, aux2[1], stats


def _leaves(tree: PyTree):
    return jax.tree_util.tree_leaves(tree)

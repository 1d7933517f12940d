"""Fit material presets to photo packets with optimistix (``lookdev fit``).

    fit(packet, start, bind=None, params=None, solver="lm", max_steps=40, resolution=1.0, out=None) -> FitResult

Method
------
* **Unknowns.** Every fitted scalar (one RGB channel of a colour counts as one) lives in an
  unconstrained variable ``z``; the renderer sees ``p(z)``, so a fit can never leave a
  parameter's range or produce NaN (optimistix has no bounds for least squares):
  ``[lo, hi]`` ranges use ``p = lo + (hi - lo) * sigmoid(z)``; ``[lo, inf)`` ranges use
  ``p = lo + exp(20 tanh(z / 20))`` (a log parametrisation, softly clipped to e^+-20 so
  exp cannot overflow). Fitted photo exposures are ``6 tanh(z / 6)`` stops.
* **Residual.** Over all ``fit`` photos jointly, at every pixel inside the photo's mask
  AND fully covered by the render (coverage >= 0.999, so silhouettes mixed with an
  unknown background do not pull the fit). The space is **sRGB-encoded radiance**
  (IEC 61966-2-1 curve, linear toe, extended above 1): roughly perceptually even and,
  unlike log, bounded in slope near black. Each channel difference ``d`` goes through a
  sqrt-Cauchy transform ``d * sqrt(log1p(u) / u), u = (d / c)^2, c = 0.04`` so the squared
  residual is the Cauchy loss ``c^2 log(1 + (d/c)^2)``: highlights, edges and noise cannot
  dominate. Each photo is weighted by ``1 / sqrt(3 K)`` (K its pixels) so every photo
  counts the same and the loss is a mean, independent of the resolution.
* **Static work once.** ``shading.build_static`` (G-buffers, shadows, thickness, grids)
  runs once per photo and level; each step only re-shades. Each level is ONE
  ``optx.least_squares`` call (``throw=False``) inside a module-level ``eqx.filter_jit``:
  the residual is traced and compiled once per level however many steps run, and a second
  fit of the same problem structure reuses the compiled code (``TRACES`` counts traces,
  ``FitResult.compiles`` per level). The final level's program also returns the Jacobian
  and the before/after images, so nothing else compiles the shading graph again. Live
  progress comes from the solver's ``verbose`` hook through ``jax.debug.callback``.
* **Which unknowns.** Every selected key of every slot that some fit-photo pixel (inside the
  mask, fully covered) shows; other slots (a board outside the masks) keep their start values
  and are listed in ``fit.json`` ``not_fitted``.
* **Cheap Jacobians.** The data residual has a custom JVP that materialises J in two
  groups (variables feeding a scatter/softening blur, and the rest, whose tangents skip the
  blurs) and returns ``J @ t``; the solver's batched forward mode then costs a matmul.
* **Scaling and a weak prior.** Residuals are multiplied by 30 so ``J^T J`` dwarfs the
  solvers' initial damping (else LM takes a tiny first step and its Cauchy test stops
  it), and ``3e-3 (z - z_start)`` rows pin directions the photos cannot see (the fit
  leaves them at the start instead of drifting; they are then flagged).
* **Coarse to fine.** Level 0 at 0.5 x ``resolution`` with ss <= 2 and a 48-voxel scatter
  grid, then level 1 at ``resolution`` with the requested quality. Level 0 runs only when the
  final photos are at least 320 px on their short side: below that a second level costs more
  (its own static build and compile, ~15 s at 160 px on 2 cores) than its cheap steps save.
  ``max_steps`` applies to each level. Statics are built like ``lookdev render`` builds them
  for the level's starting values.
* **Solvers.** ``lm``: ``optx.LevenbergMarquardt``; ``gauss-newton``: ``optx.GaussNewton``
  (SVD least squares, so degenerate directions take the minimum-norm step); ``bfgs``:
  ``optx.BFGS`` on the scalar loss; each wrapped in ``optx.BestSoFar*`` so the best point
  seen is kept. rtol 1e-3, atol 1e-6.
* **Uncertainty.** ``J`` (jacfwd of the residual in z at the solution). Covariance
  ``s^2 (J^T J)^-1`` with ``s^2 = sum r^2 / (m - n)``, inverted by SVD of the column-
  normalised J with singular values floored at 1e-6 of the largest (degenerate directions
  get huge variances instead of being dropped). Standard errors are mapped to preset units
  with dp/dz. A parameter is **unconstrained** when the photos barely inform it:
  marginal sensitivity ``1 / sqrt((J^T J)^-1_jj)`` below 1e-3 (sRGB RMS per natural unit:
  absolute for [0, 1]-like params, relative for the others) or standard error above 0.25
  natural units; and directions with a singular value under 1e-3 of the largest are
  reported in ``degenerate`` (e.g. pre_tint vs post_tint, whose product is all that shows).
* **CIEDE2000** (``lookdev.metrics.delta_e2000``, colour-science) is reported at the final
  level inside the photo mask (the report's definition), for fit and holdout photos.
"""
from __future__ import annotations

import dataclasses
import datetime as _dt
import json
import math
import threading
import time
from pathlib import Path
from typing import Any, Callable, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..io.errors import LookdevError
from ..io.images import resize_area, srgb_encode
from ..io.preset import INF, PARAMS, SECTIONS, SPECS, Preset, load_preset, save_preset, with_values

# every core parameter a photo can show (the list plus the softening distance, the Gummi
# amount, the reflection's IOR and the small specular): measured on the chicken-slab references,
# fitting these too cut the backlit photo's error from 10.1 to 3.7 (they set the grazing sheen).
DEFAULT_KEYS = ("diffuse.color", "diffuse.softening", "diffuse.softening_distance", "scatter.distance",
                "scatter.pre_tint", "scatter.post_tint", "scatter.amount", "scatter.blend", "gummi.falloff",
                "gummi.amount", "reflection.strength", "reflection.softness", "reflection.ior", "specular.strength",
                "specular.roughness")
SOLVERS = ("lm", "gauss-newton", "bfgs")
CAUCHY = 0.04       # robust scale, sRGB units (~10 8-bit levels)
RTOL, ATOL = 1e-3, 1e-6
Z_LOG = 20.0        # log-parametrised values stay within exp(+-20) of ``lo``
Z_SIG = 7.0         # starting values are clamped to sigmoid(+-7) of their range
Z_EXP = 6.0         # fitted exposure within +-6 stops
COVERED = 0.999     # a residual pixel must be fully covered by the render
COARSE_MIN_PX = 320  # the coarse level runs only for photos at least this big (final level)
SENS_MIN = 1e-3     # unconstrained: marginal sensitivity below this ...
STDERR_MAX = 0.25   # ... or standard error above this (natural units)
DEGENERATE = 1e-3   # singular value ratio of a degenerate direction
FORMAT = "lookdev-fit/1"


# --------------------------------------------------------------------------- parameter selection

BACKLIT_COS = -0.3   # light and camera more than ~107 degrees apart, seen from the food


def backlit(photo, centre) -> bool:
    """True when one of ``photo``'s lights (not the dome) shines from behind the food at ``centre``
    (3,) toward the camera. Distant lights use their travel direction (packet spec)."""
    cam = np.asarray(photo.camera.position, np.float64) - centre
    for L in photo.lights:
        if L.kind == "dome":
            continue
        if L.kind == "distant":
            to_l = -np.asarray(L.direction, np.float64)
        else:
            to_l = np.asarray(L.position, np.float64) - centre
        if np.dot(to_l, cam) < BACKLIT_COS * np.linalg.norm(to_l) * np.linalg.norm(cam):
            return True
    return False


def select_params(spec: str | Sequence[str] | None) -> tuple[str, ...]:
    """Dotted keys to fit from ``--params`` (comma list; a section name means all its fit keys).

    None -> :data:`DEFAULT_KEYS`. Unknown or non-fittable keys raise LookdevError naming --params.
    """
    if spec is None:
        return DEFAULT_KEYS
    items = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec)]
    items = [s for s in items if s]
    if not items:
        raise LookdevError("--params is empty; give keys like diffuse.color,scatter.distance", key="--params")
    out: list[str] = []
    for it in items:
        if it in SPECS:
            if not SPECS[it].fit:
                raise LookdevError(f"parameter {it!r} cannot be fitted from photos", key="--params")
            keys = [it]
        elif it in SECTIONS:
            keys = [p.key for p in PARAMS if p.section == it and p.fit]
            if not keys:
                raise LookdevError(f"section {it!r} has no parameter a photo can inform", key="--params")
        else:
            import difflib

            close = difflib.get_close_matches(it, list(SPECS) + list(SECTIONS), n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise LookdevError(f"unknown parameter {it!r}{hint}", key="--params")
        out += [k for k in keys if k not in out]
    return tuple(out)


@dataclasses.dataclass(frozen=True)
class _Var:
    slot: str
    key: str
    comp: int        # channel of a colour, -1 for scalars
    lo: float
    hi: float        # finite stand-in for log variables (never used there)
    log: bool

    @property
    def label(self) -> str:
        return f"{self.slot}/{self.key}" + (f"[{self.comp}]" if self.comp >= 0 else "")

    @property
    def relative(self) -> bool:
        """Natural unit: relative (log) change, unless the range is [0, 1]-like."""
        return self.log or (self.hi - self.lo) > 1.5


def _offsets(n_slots: int) -> dict[str, tuple[int, int]]:
    off, out = 0, {}
    for p in PARAMS:
        out[p.key] = (off, p.size)
        off += n_slots * p.size
    return out


def _flatten(params_by_slot: dict[str, dict], slots: tuple[str, ...]) -> np.ndarray:
    return np.concatenate([np.stack([np.asarray(params_by_slot[s][p.key], np.float32).reshape(p.size) for s in slots])
                           .reshape(-1) for p in PARAMS]).astype(np.float32)


def _unflatten(theta, n_slots: int) -> dict:
    out = {}
    for p in PARAMS:
        off, size = _offsets(n_slots)[p.key]
        v = theta[off:off + n_slots * size]
        out[p.key] = v.reshape(n_slots, 3) if size == 3 else v
    return out


def _to_z(v: float, var: _Var) -> float:
    if var.log:
        x = math.log(max(v - var.lo, 1e-4))
        x = max(min(x, 0.99 * Z_LOG), -0.99 * Z_LOG)
        return Z_LOG * math.atanh(x / Z_LOG)
    u = (v - var.lo) / (var.hi - var.lo)
    s = 1.0 / (1.0 + math.exp(Z_SIG))
    u = min(max(u, s), 1.0 - s)
    return math.log(u / (1.0 - u))


def _from_z_np(z: np.ndarray, lo: np.ndarray, hi: np.ndarray, is_log: np.ndarray) -> np.ndarray:
    z = np.asarray(z, np.float64)
    sig = lo + (hi - lo) / (1.0 + np.exp(-z))
    lg = lo + np.exp(Z_LOG * np.tanh(z / Z_LOG))
    return np.where(is_log, lg, sig)


def _dp_dz_np(z, lo, hi, is_log) -> np.ndarray:
    z = np.asarray(z, np.float64)
    s = 1.0 / (1.0 + np.exp(-z))
    t = np.tanh(z / Z_LOG)
    return np.where(is_log, np.exp(Z_LOG * t) * (1 - t * t), (hi - lo) * s * (1 - s))


# --------------------------------------------------------------------------- residual (pure JAX)

def robust(d, c: float = CAUCHY):
    """sqrt-Cauchy transform: ``robust(d)^2 = c^2 log(1 + (d/c)^2)``, ~d for small d, sign kept."""
    u = jnp.square(d / c)
    small = u < 1e-4
    us = jnp.where(small, 1.0, u)
    f = jnp.where(small, 1.0 - 0.5 * u, jnp.log1p(us) / us)
    return d * jnp.sqrt(f)


class _PhotoData(eqx.Module):
    static: Any               # shading.StaticPhoto
    idx: jax.Array            # (K,) i32 flat pixel index of residual pixels
    target: jax.Array         # (K,3) f32 sRGB-encoded photo
    weight: jax.Array         # () f32, SCALE / sqrt(3K * n_photos)
    exp_index: int = eqx.field(static=True)   # index into z of this photo's exposure, -1 none


class _Args(eqx.Module):
    """Everything the residual needs besides z. Static metadata (tuples) routes z to parameters:

    keys: ((key, z positions, flat positions in the (S, size) stacked array), ...);
    loc: per z index (group, index within the group); group 0 holds the variables that feed a
    scatter/softening blur (``BLUR_KEYS``), group 1 all others and the exposures.
    """

    base: dict                # key -> (S,) | (S,3) f32 stacked values (unfitted keys stay at these)
    lo: jax.Array             # (n,) per fitted scalar
    hi: jax.Array
    is_log: jax.Array
    z_ref: jax.Array          # (N,) prior centre (the start)
    photos: tuple
    keys: tuple = eqx.field(static=True)
    loc: tuple = eqx.field(static=True)
    group_a: tuple = eqx.field(static=True)
    group_b: tuple = eqx.field(static=True)


BLUR_KEYS = ("scatter.distance", "scatter.pre_tint", "diffuse.softening_distance")
PRIOR = 3e-3   # weak pull toward the start in z: pins directions the photos do not see
SCALE = 30.0   # residual scale: keeps J^T J >> the solver's initial damping (1), else LM stops early


def _params(za, zb, a: _Args) -> dict:
    """Stacked shading parameters (key -> (S,) | (S,3)) from the two variable groups."""
    out = dict(a.base)
    for key, zpos, flat in a.keys:
        g = a.loc[zpos[0]][0]
        src = za if g == 0 else zb
        zz = src[np.array([a.loc[p][1] for p in zpos])]
        sel = np.array(zpos)
        lo, hi = a.lo[sel], a.hi[sel]
        sig = lo + (hi - lo) * jax.nn.sigmoid(zz)
        lg = lo + jnp.exp(Z_LOG * jnp.tanh(zz / Z_LOG))
        vals = jnp.where(a.is_log[sel], lg, sig)
        out[key] = out[key].reshape(-1).at[np.array(flat)].set(vals).reshape(out[key].shape)
    return out


def _exposure(zb, a: _Args, exp_index: int):
    if exp_index < 0:
        return 1.0
    return jnp.exp2(Z_EXP * jnp.tanh(zb[a.loc[exp_index][1]] / Z_EXP))


def _data(za, zb, a: _Args):
    """(m,) data residual over the fit photos (robust, sRGB, weighted)."""
    from ..shading import model as shading

    params = _params(za, zb, a)
    rs = []
    for ph in a.photos:
        img = shading.shade(params, ph.static).reshape(-1, 3)
        pred = img[ph.idx] * _exposure(zb, a, ph.exp_index)
        d = srgb_encode(pred, clip=False) - ph.target
        rs.append((robust(d) * ph.weight).reshape(-1))
    return jnp.concatenate(rs)


class _Hold:
    """Identity-hashed holder of the static (non-array) half of _Args for custom_jvp."""

    def __init__(self, v):
        self.v = v


def _data_residual(z, a: _Args):
    """The data residual with a Jacobian-materialising JVP rule.

    Plain forward mode (``jacfwd`` inside the solver) would push every basis tangent through
    the scatter blurs. Here the rule builds J in two groups: the few variables that feed a
    blur (group 0), and the rest (group 1), whose tangents then skip the blurs (symbolic
    zeros); the tangent returned is ``J @ t``, so batching over tangents costs a matmul.
    The arrays of ``a`` are explicit arguments (a closure over tracers would leak); their
    tangents are taken as zero (nothing differentiates with respect to the data).
    """
    dyn, static = eqx.partition(a, eqx.is_array)
    return _data_cj(_Hold(static), z, dyn)


def _data_cj_impl(hold, z, dyn):
    a = eqx.combine(dyn, hold.v)
    ia, ib = np.array(a.group_a, np.int32), np.array(a.group_b, np.int32)
    return _data(z[ia], z[ib], a)


_data_cj = jax.custom_jvp(_data_cj_impl, nondiff_argnums=(0,))


@_data_cj.defjvp
def _data_cj_jvp(hold, primals, tangents):
    z, dyn = primals
    t = tangents[0]
    a = eqx.combine(dyn, hold.v)
    ia, ib = np.array(a.group_a, np.int32), np.array(a.group_b, np.int32)
    za, zb = z[ia], z[ib]
    r = _data(za, zb, a)
    cols = jnp.zeros((r.shape[0], z.shape[0]), r.dtype)
    if len(ia):
        cols = cols.at[:, ia].set(jax.jacfwd(lambda q: _data(q, zb, a))(za))
    if len(ib):
        cols = cols.at[:, ib].set(jax.jacfwd(lambda q: _data(za, q, a))(zb))
    return r, cols @ t


def _residual(z, a: _Args):
    """(m + N,) residual: the data residual and the weak prior; aux {'loss': 0.5 sum r^2}."""
    r = jnp.concatenate([_data_residual(z, a), PRIOR * (z - a.z_ref)])
    return r, {"loss": 0.5 * jnp.sum(r * r)}


def _images(z, a: _Args, statics: tuple, exp_index: tuple[int, ...]):
    """(h, w, 3) renders of ``statics`` at z (exposure fitted where exp_index >= 0)."""
    from ..shading import model as shading

    TRACES["images"] += 1
    ia, ib = np.array(a.group_a, np.int32), np.array(a.group_b, np.int32)
    za, zb = z[ia], z[ib]
    params = _params(za, zb, a)
    return tuple(shading.shade(params, st) * _exposure(zb, a, e) for st, e in zip(statics, exp_index))


_images_jit = eqx.filter_jit(_images)


# --------------------------------------------------------------------------- solver driver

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


def _make_solver(name: str):
    import lineax as lx
    import optimistix as optx

    # module-level verbose hook + equal fields: equal solvers, so jax's jit cache is reused
    if name == "lm":
        return optx.BestSoFarLeastSquares(optx.LevenbergMarquardt(rtol=RTOL, atol=ATOL, verbose=_verbose))
    if name == "gauss-newton":
        return optx.BestSoFarLeastSquares(optx.GaussNewton(rtol=RTOL, atol=ATOL, verbose=_verbose,
                                                           linear_solver=lx.AutoLinearSolver(well_posed=False)))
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


# Incremented only while jax traces (= compiles). Process-wide on purpose: the compiled
# programs are shared by every fit in the process, and this counts how often they are built.
TRACES = {"solve": 0, "jacobian": 0, "images": 0}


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
               on_step: Callable[[int, float, float], None] | None, final=None) -> _LevelRun:
    """One optimistix solve (jitted once per problem structure; steps run inside it)."""
    t0 = time.perf_counter()
    solver = _make_solver(solver_name)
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


# --------------------------------------------------------------------------- data per level

@dataclasses.dataclass
class _PhotoLevel:
    photo: Any
    static: Any
    target_lin: np.ndarray     # (h, w, 3) photo at this level, exposure applied
    mask_fit: np.ndarray       # (h, w) bool residual pixels
    mask_metric: np.ndarray    # (h, w) bool the photo mask (>= 0.5 after resampling)
    exp_index: int


BUILD_THREADS = 2   # photos' static data built side by side (numpy and XLA release the GIL)


def _build_level(pk, scene, photos, presets, settings, scale, max_distance, exp_index) -> list[_PhotoLevel]:
    from ..shading import model as shading
    from ..io.packet import load_mask, load_photo

    def one(ph):
        st = shading.build_static(pk, scene, ph, presets, settings, scale, max_distance=max_distance)
        shape = (st.height, st.width)
        img = resize_area(load_photo(pk, ph), shape)
        m = resize_area(load_mask(pk, ph).astype(np.float32), shape)
        cov = shading.coverage(st)
        return _PhotoLevel(ph, st, img, (m >= COVERED) & (cov >= COVERED), m >= 0.5, exp_index.get(ph.name, -1))

    if len(photos) < 2 or BUILD_THREADS < 2:
        return [one(ph) for ph in photos]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(BUILD_THREADS) as ex:
        return list(ex.map(one, photos))


def _make_args(levels: list[_PhotoLevel], base: dict, vars_: list, n_exp: int, lo, hi, is_log, z_ref) -> _Args:
    fits = [pl for pl in levels if pl.photo.role == "fit"]
    data = []
    for pl in fits:
        idx = np.flatnonzero(pl.mask_fit.reshape(-1)).astype(np.int32)
        if len(idx) == 0:
            raise LookdevError("no pixel of this fit photo is both inside its mask and covered by the food",
                               file=pl.photo.file, key=f"{pl.photo.key}.mask")
        tgt = srgb_encode(pl.target_lin.reshape(-1, 3)[idx], clip=False)
        w = SCALE / math.sqrt(3.0 * len(idx) * len(fits))
        data.append(_PhotoData(pl.static, jnp.asarray(idx), jnp.asarray(tgt), jnp.float32(w), pl.exp_index))
    slots = list(dict.fromkeys(v.slot for v in vars_))
    all_slots = levels[0].static.slot_names
    keys: dict[str, tuple[list, list]] = {}
    for i, v in enumerate(vars_):
        zp, fl = keys.setdefault(v.key, ([], []))
        zp.append(i)
        fl.append(all_slots.index(v.slot) * SPECS[v.key].size + max(v.comp, 0))
    grp = [0 if v.key in BLUR_KEYS else 1 for v in vars_] + [1] * n_exp
    loc, counts = [], [0, 0]
    for g in grp:
        loc.append((g, counts[g]))
        counts[g] += 1
    del slots
    return _Args(base={k: jnp.asarray(v, jnp.float32) for k, v in base.items()},
                 lo=jnp.asarray(lo, jnp.float32), hi=jnp.asarray(hi, jnp.float32), is_log=jnp.asarray(is_log),
                 z_ref=jnp.asarray(z_ref, jnp.float32), photos=tuple(data),
                 keys=tuple((k, tuple(zp), tuple(fl)) for k, (zp, fl) in keys.items()), loc=tuple(loc),
                 group_a=tuple(i for i, g in enumerate(grp) if g == 0),
                 group_b=tuple(i for i, g in enumerate(grp) if g == 1))


# --------------------------------------------------------------------------- uncertainty

def _uncertainty(J: np.ndarray, r: np.ndarray, z: np.ndarray, vars_: list[_Var], lo, hi, is_log) -> dict:
    """Standard errors (preset units, packet lengths) and constraint flags from the Jacobian J (m, n+e) in z."""
    n = len(vars_)
    J = np.asarray(J, np.float64)
    m = J.shape[0]
    dof = max(m - J.shape[1], 1)
    s2 = float(np.sum(np.asarray(r, np.float64) ** 2) / dof)
    norms = np.linalg.norm(J, axis=0)
    live = norms > 0
    Jn = np.where(live, J / np.where(live, norms, 1.0), 0.0)
    U, S, Vt = np.linalg.svd(Jn, full_matrices=False)
    smax = float(S.max()) if S.size and S.max() > 0 else 1.0
    Sf = np.maximum(S, smax * 1e-6)
    inv_n = (Vt.T / Sf ** 2) @ Vt                           # (J_n^T J_n)^-1
    inv_z = inv_n / np.outer(np.where(live, norms, 1.0), np.where(live, norms, 1.0))
    diag = np.where(live, np.diag(inv_z), np.inf)
    zp = z[:n]
    vals = _from_z_np(zp, lo, hi, is_log)
    dpdz = _dp_dz_np(zp, lo, hi, is_log)
    nat = np.array([1.0 / max(v - var.lo, 1e-12) if var.relative else 1.0 for v, var in zip(vals, vars_)])
    dudz = dpdz * nat                                       # natural units per unit z
    with np.errstate(divide="ignore", invalid="ignore"):
        sens = np.where(np.isfinite(diag[:n]) & (diag[:n] > 0), 1.0 / np.sqrt(diag[:n]) / np.maximum(dudz, 1e-30), 0.0)
        se_z = np.sqrt(s2 * diag[:n])
    se_p = se_z * dpdz
    se_u = se_z * dudz
    flagged = [(sens[i] < SENS_MIN) or not np.isfinite(se_u[i]) or (se_u[i] > STDERR_MAX) for i in range(n)]
    degenerate = []
    for k in np.nonzero(S < DEGENERATE * smax)[0]:
        members = [vars_[j].label for j in range(n) if abs(Vt[k, j]) > 0.3]
        if len(members) >= 1:
            degenerate.append(members)
    for j in range(n):
        if not live[j]:
            degenerate.append([vars_[j].label])
    degenerate = [list(g) for g in dict.fromkeys(tuple(g) for g in degenerate)]
    return {"values": vals, "stderr": se_p, "stderr_natural": se_u, "sensitivity": sens, "flagged": flagged,
            "degenerate": degenerate, "residual_variance": s2, "singular_values": (S / smax).tolist()}


# --------------------------------------------------------------------------- result

@dataclasses.dataclass
class FitResult:
    """Outcome of :func:`fit`.

    presets: slot -> fitted Preset (the start preset's units; sections fitted are switched on);
    params / stderr: slot -> {key: float | [r, g, b]} fitted values and standard errors in
    preset units; unconstrained: 'slot/key' the photos do not inform (flagged, not fitted);
    degenerate: groups of 'slot/key[c]' sharing a near-zero singular direction; result: the
    optimistix RESULTS name of the final level; converged; steps (all levels); seconds;
    losses (per step); photos: per photo dict(name, role, delta_e2000_mean_before/after,
    exposure_fitted); compiles: traces of the jitted step per level (1 each); report: fit.json
    content; out: the output folder or None.
    """

    presets: dict[str, Preset]
    params: dict[str, dict]
    stderr: dict[str, dict]
    unconstrained: list[str]
    degenerate: list[list[str]]
    result: str
    converged: bool
    steps: int
    seconds: float
    losses: list[float]
    levels: list[int]
    photos: list[dict]
    compiles: list[int]
    report: dict
    images: dict = dataclasses.field(default_factory=dict, repr=False)
    out: Path | None = None

    def photo(self, name: str) -> dict:
        return next(p for p in self.photos if p["name"] == name)


def _mean_de(ref: np.ndarray, img: np.ndarray, mask: np.ndarray) -> float | None:
    from ..tools.metrics import delta_e2000

    if not mask.any():
        return None
    return float(delta_e2000(ref, img)[mask].mean())


def _as_preset(p) -> Preset:
    return p if isinstance(p, Preset) else load_preset(p)


def _value_out(v, spec, factor):
    s = factor ** spec.length
    if spec.size == 3:
        return [float(x) * s for x in np.asarray(v).reshape(3)]
    return float(np.asarray(v).reshape(())) * s


# --------------------------------------------------------------------------- the fit

def fit(packet, start: Preset | str | Path, bind: dict[str, Preset | str | Path] | None = None,
        params: str | Sequence[str] | None = None, solver: str = "lm", max_steps: int = 40, resolution: float = 1.0,
        out: str | Path | None = None, *, quality: str = "draft", coarse: bool | None = None, progress: bool = True,
        console=None) -> FitResult:
    """Fit the packet's material slots to its ``fit`` photos, starting from ``start`` (every slot)
    or ``bind[slot]``. Writes SLOT.toml, fit.json, PNGs and loss.png into ``out`` when given.

    ``params``: keys / sections to fit (see :func:`select_params`); ``solver``: lm | gauss-newton |
    bfgs; ``max_steps`` per coarse-to-fine level; ``resolution``: scale of the photos at the final
    level; ``quality``: RenderSettings name for the statics; ``coarse``: run the 0.5x level
    first (True), never (False), or when the photos are at least COARSE_MIN_PX on their short
    side (None, the default).
    """
    from ..shading import model as shading
    from ..io.packet import Packet, load_packet
    from ..tools.rendering import RenderCache

    t_start = time.perf_counter()
    if solver not in SOLVERS:
        raise LookdevError(f"unknown solver {solver!r} ({' | '.join(SOLVERS)})", key="--solver")
    if not max_steps or max_steps < 1:
        raise LookdevError("--max-steps must be at least 1", key="--max-steps")
    if not (resolution > 0):
        raise LookdevError("--resolution must be positive", key="--resolution")
    pk = packet if isinstance(packet, Packet) else load_packet(packet)
    keys = select_params(params)
    bind = dict(bind or {})
    for s in bind:
        if s not in pk.slots:
            raise LookdevError(f"--bind names slot {s!r}, which the packet does not have (slots: {', '.join(pk.slots)})",
                               file=pk.file, key="objects.material")
    start_p = _as_preset(start)
    starts = {s: _as_preset(bind[s]) if s in bind else start_p for s in pk.slots}
    inputs = tuple(p.file.resolve() for p in starts.values() if p.file is not None)
    if out is not None:
        out = Path(out)
        for s in pk.slots:
            if (out / f"{s}.toml").resolve() in inputs:
                raise LookdevError(f"the output {s}.toml would overwrite a start preset; choose another output folder",
                                   file=out / f"{s}.toml", key="-o")
    fit_photos = pk.photos_with_role("fit")
    if not fit_photos:
        raise LookdevError("the packet has no photo with role = \"fit\"", file=pk.file, key="photos")
    slots = tuple(pk.slots)

    # sections fitted but absent in a start preset: switched on with their defaults
    work: dict[str, Preset] = {}
    for s in slots:
        p = starts[s]
        turn_on = {SPECS[k].section for k in keys} - set(p.sections)
        vals = {q.key: q.default for q in PARAMS if q.section in turn_on}
        work[s] = with_values(p, vals) if vals else p
    vals_pk = {s: {k: np.asarray(v, np.float32) for k, v in work[s].converted(pk.units).values.items()} for s in slots}

    con = console
    if progress and con is None:
        from rich.console import Console

        con = Console(stderr=True)
    small = min(min(p.height, p.width) for p in fit_photos) * resolution
    two = (small >= COARSE_MIN_PX) if coarse is None else bool(coarse) and small * 0.5 >= 8
    scales = [0.5 * resolution, resolution] if two else [resolution]
    cache = RenderCache()
    scene = cache.scene(pk)
    timings = {"static": 0.0}
    fit_warnings = []
    food = [o for o in scene.objects if o.closed] or list(scene.objects)
    V = np.concatenate([o.vertices for o in food])
    centre = 0.5 * (V.min(0) + V.max(0))
    if any(k.split(".")[0] in ("scatter", "gummi") for k in keys) and not any(backlit(ph, centre) for ph in fit_photos):
        # measured on potato-sphere: fitting two front-lit photos left the backlit holdout at
        # CIEDE2000 8.5 (scatter and Gummi came out unconstrained); with one backlit fit photo, 1.9
        fit_warnings.append("no fit photo is backlit: scatter and Gummi (translucency) are barely constrained; "
                            "add a photo lit from behind the food for a preset that holds up in backlight")
        if con is not None:
            con.print(f"[yellow]warning:[/yellow] {fit_warnings[-1]}")

    def level_settings(last: bool):
        st = shading.RenderSettings.named(quality)
        if not last:  # early steps are cheap: fewer supersamples and a coarser scatter grid
            st = dataclasses.replace(st, ss=min(st.ss, 2), grid=min(st.grid, 48))
        return st

    # level 0's statics come first (built for the start values): the slots its fit photos show
    # decide the unknowns. A slot no fit pixel shows (a board outside the masks) keeps its
    # start values instead of adding columns the photos cannot fill.
    tt = time.perf_counter()
    with _status(con, f"level 0: building static data at {scales[0]:g}x"):
        levels0 = _build_level(pk, scene, pk.photos if len(scales) == 1 else fit_photos,
                               {s: work[s].converted(pk.units) for s in slots}, level_settings(len(scales) == 1),
                               scales[0], None, {})
    timings["static"] += time.perf_counter() - tt
    seen = set()
    for pl in levels0:
        if pl.photo.role == "fit":
            st0 = pl.static
            on = pl.mask_fit.reshape(-1)[np.asarray(st0.pix)]
            seen |= {st0.slot_names[i] for i in np.unique(np.asarray(st0.slot)[on])}
    unseen = [s for s in slots if s not in seen]

    vars_: list[_Var] = []
    offs = _offsets(len(slots))
    var_idx = []
    for si, s in enumerate(slots):
        if s in unseen:
            continue
        for k in keys:
            sp = SPECS[k]
            for c in (range(3) if sp.size == 3 else [-1]):
                is_log = sp.hi == INF
                vars_.append(_Var(s, k, c, sp.lo, sp.lo + 1.0 if is_log else sp.hi, is_log))
                off, size = offs[k]
                var_idx.append(off + si * size + max(c, 0))
    lo = np.array([v.lo for v in vars_], np.float64)
    hi = np.array([v.hi for v in vars_], np.float64)
    is_log = np.array([v.log for v in vars_], bool)
    theta0 = _flatten(vals_pk, slots)
    z0 = np.array([_to_z(float(theta0[i]), v) for i, v in zip(var_idx, vars_)], np.float64)
    exp_photos = [ph.name for ph in fit_photos if ph.exposure_uncertain]
    exp_index = {name: len(vars_) + i for i, name in enumerate(exp_photos)}
    z = np.concatenate([z0, np.zeros(len(exp_photos))]).astype(np.float32)
    z_start = z.copy()
    for pl in levels0:
        pl.exp_index = exp_index.get(pl.photo.name, -1)
    if unseen and con is not None:
        con.print(f"[yellow]not fitted (no fit-photo pixel inside a mask shows them; kept as given):[/yellow] {', '.join(unseen)}")

    losses, lev_of_step, compiles, runs = [], [], [], []
    final_levels = None
    final_args = None
    for li, scale in enumerate(scales):
        cur = _from_z_np(z[:len(vars_)], lo, hi, is_log)
        theta_cur = theta0.copy()
        theta_cur[np.asarray(var_idx)] = cur
        cur_params = _unflatten(theta_cur, len(slots))
        # statics as `lookdev render` builds them for the current values (scatter grid margin)
        cur_presets = {s: with_values(work[s].converted(pk.units), {k: np.asarray(cur_params[k][si]) for k in keys})
                       for si, s in enumerate(slots)}
        last = li == len(scales) - 1
        photos = pk.photos if last else fit_photos
        tt = time.perf_counter()
        if li == 0:
            levels = levels0
        else:
            with _status(con, f"level {li}: building static data at {scale:g}x"):
                levels = _build_level(pk, scene, photos, cur_presets, level_settings(last), scale, None, exp_index)
        timings["static"] += time.perf_counter() - tt
        args = _make_args(levels, cur_params, vars_, len(exp_photos), lo, hi, is_log, z_start)
        label = f"{scale:g}x"
        final = (jnp.asarray(z_start), tuple(pl.static for pl in levels), tuple(pl.exp_index for pl in levels)) \
            if last else None
        run = _run_level(solver, z, args, max_steps, _progress_line(con, label) if con is not None else None, final)
        if con is not None:
            con.print(f"  level {label}: {run.steps} steps, {run.result}, loss {run.losses[-1] if run.losses else float('nan'):.4g}, "
                      f"{run.seconds:.1f} s")
        z = run.z
        timings[f"solve_{label}"] = run.seconds
        losses += run.losses
        lev_of_step += [li] * len(run.losses)
        compiles.append(run.traces)
        runs.append(run)
        final_levels, final_args = levels, args

    # ---- uncertainty at the solution (final level)
    a = final_args
    tt = time.perf_counter()
    statics = tuple(pl.static for pl in final_levels)
    eidx = tuple(pl.exp_index for pl in final_levels)
    if runs[-1].final is not None:   # computed inside the final solve
        J, r, img_before, img_after = runs[-1].final
    else:                            # the solve fell back to its start: evaluate there
        J, r = _jacobian(jnp.asarray(z), a)
        img_before = _images_jit(jnp.asarray(z_start), a, statics, eidx)
        img_after = _images_jit(jnp.asarray(z), a, statics, eidx)
    J, r = np.asarray(J) / SCALE, np.asarray(r) / SCALE   # per-pixel mean units (thresholds)
    img_before = [np.asarray(x) for x in img_before]
    img_after = [np.asarray(x) for x in img_after]
    unc = _uncertainty(J, r, z, vars_, lo, hi, is_log)
    timings["uncertainty"] = time.perf_counter() - tt
    photo_rows, images = [], {}
    for pl, b, f in zip(final_levels, img_before, img_after):
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(b))):
            raise LookdevError("the fitted render has non-finite pixels (please report this packet)", file=pk.file,
                               key=pl.photo.key)
        row = {"name": pl.photo.name, "role": pl.photo.role,
               "delta_e2000_mean_before": _mean_de(pl.target_lin, b, pl.mask_metric),
               "delta_e2000_mean_after": _mean_de(pl.target_lin, f, pl.mask_metric),
               "pixels_fit": int(pl.mask_fit.sum()) if pl.photo.role == "fit" else 0,
               "pixels_metric": int(pl.mask_metric.sum())}
        if pl.exp_index >= 0:
            row["exposure_fitted"] = float(Z_EXP * math.tanh(float(z[pl.exp_index]) / Z_EXP))
        photo_rows.append(row)
        images[pl.photo.name] = {"reference": pl.target_lin, "before": b, "after": f}

    # ---- presets in their own units
    result = runs[-1].result
    converged = result == "successful"
    date = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()
    fit_after = [p["delta_e2000_mean_after"] for p in photo_rows if p["role"] == "fit" and p["delta_e2000_mean_after"] is not None]
    hold_after = [p["delta_e2000_mean_after"] for p in photo_rows if p["role"] == "holdout" and p["delta_e2000_mean_after"] is not None]
    vals = unc["values"]
    out_presets, out_params, out_stderr, slot_unc = {}, {}, {}, {}
    flagged_labels = []
    for s in slots:
        mine = [i for i, v in enumerate(vars_) if v.slot == s]
        pv: dict[str, Any] = {}
        se: dict[str, Any] = {}
        fl: list[str] = []
        for i in mine:
            v = vars_[i]
            if v.comp < 0:
                pv[v.key] = float(vals[i])
                se[v.key] = float(unc["stderr"][i])
            else:
                pv.setdefault(v.key, [0.0, 0.0, 0.0])[v.comp] = float(vals[i])
                se.setdefault(v.key, [0.0, 0.0, 0.0])[v.comp] = float(unc["stderr"][i])
            if unc["flagged"][i] and v.key not in fl:
                fl.append(v.key)
        units = starts[s].units
        factor = {"mm": 1.0, "cm": 10.0, "m": 1000.0}
        f = factor[pk.units] / factor[units]  # one packet unit in preset units
        base = work[s].converted(pk.units)
        fitted = with_values(base, {k: np.asarray(v) for k, v in pv.items()}).converted(units)
        out_params[s] = {k: _value_out(v, SPECS[k], f) for k, v in pv.items()}
        out_stderr[s] = {k: _value_out(v, SPECS[k], f) for k, v in se.items()}
        # the sanitised value written (clamped exactly into range)
        for k in out_params[s]:
            out_params[s][k] = list(fitted.values[k]) if SPECS[k].size == 3 else fitted.values[k]
        slot_unc[s] = fl
        flagged_labels += [f"{s}/{k}" for k in fl]
        prov = {"packet": str(pk.root), "packet_name": pk.name,
                "start": str(starts[s].file) if starts[s].file else starts[s].name, "date": date, "solver": solver,
                "result": result, "fitted": list(pv),
                "delta_e2000_fit_before": _mean([p["delta_e2000_mean_before"] for p in photo_rows if p["role"] == "fit"]),
                "delta_e2000_fit_after": _mean(fit_after), "delta_e2000_holdout_after": _mean(hold_after),
                "unconstrained": fl}
        if s in unseen:
            prov["not_fitted"] = "no fit-photo pixel inside a mask shows this slot; values kept from the start"
        out_presets[s] = dataclasses.replace(
            fitted, name=s if _valid_name(s) else fitted.name,
            description=f"Fitted to packet {pk.name!r} from {prov['start']}", provenance=prov, file=None)

    seconds = time.perf_counter() - t_start
    report = {
        "format": FORMAT, "packet": str(pk.root), "packet_name": pk.name, "date": date,
        "start": {s: (str(starts[s].file) if starts[s].file else starts[s].name) for s in slots},
        "solver": solver, "max_steps": max_steps, "resolution": resolution, "quality": str(quality),
        "levels": scales, "seconds": seconds, "steps": sum(r_.steps for r_ in runs),
        "steps_per_level": [r_.steps for r_ in runs], "seconds_per_level": [r_.seconds for r_ in runs],
        "result": result, "converged": converged, "status": "converged" if converged else "did not converge",
        "results_per_level": [r_.result for r_ in runs],
        "loss": {"start": losses[0] if losses else None, "final": min((x for x in runs[-1].losses if math.isfinite(x)), default=None)},
        "residual": {"space": "sRGB-encoded linear Rec.709", "robust": f"sqrt-Cauchy, c = {CAUCHY}",
                     "mask": "photo mask AND render coverage >= 0.999", "metric_mask": "photo mask"},
        "slots": {s: {"params": out_params[s], "stderr": out_stderr[s], "unconstrained": slot_unc[s],
                      "fitted": s not in unseen, "preset": f"{s}.toml"} for s in slots},
        "not_fitted": unseen, "warnings": fit_warnings,
        "unconstrained": flagged_labels, "degenerate": unc["degenerate"],
        "photos": photo_rows, "compiles": compiles,
        "singular_values": unc["singular_values"], "timings": timings,
    }
    res = FitResult(out_presets, out_params, out_stderr, flagged_labels, unc["degenerate"], result, converged,
                    report["steps"], seconds, losses, lev_of_step, photo_rows, compiles, report, images, None)
    if out is not None:
        res.out = write_outputs(res, out, inputs, [f"{s:g}x" for s in scales])
        res.report["seconds"] = res.seconds = time.perf_counter() - t_start
    if con is not None:
        print_summary(res, con)
    return res


def _valid_name(s: str) -> bool:
    from ..io.validate import NAME_RE

    return NAME_RE.fullmatch(s) is not None


def _mean(xs):
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def write_outputs(res: FitResult, out: str | Path, inputs: tuple[Path, ...] = (), level_names=()) -> Path:
    """Write SLOT.toml (never over an input), PNGs, loss.png and fit.json (last, atomically)."""
    from ..io.atomic import atomic_write_text
    from ..io.images import write_png
    from ..tools.plots import loss_curve

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for s, p in res.presets.items():
        save_preset(p, out / f"{s}.toml", overwrite_inputs=inputs)
    for name, ims in res.images.items():
        for kind in ("reference", "before", "after"):
            write_png(out / f"{name}.{kind}.png", ims[kind])
    loss_curve(res.losses, res.levels, out / "loss.png", level_names, title=f"{res.report['packet_name']}: {res.result}")
    atomic_write_text(out / "fit.json", json.dumps(_finite(res.report), indent=2, allow_nan=False, default=_json_default) + "\n")
    return out


def _finite(v):
    """JSON has no inf/NaN: non-finite numbers (e.g. the stderr of an unconstrained value) -> null."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o))


# --------------------------------------------------------------------------- progress and summary

class _status:
    def __init__(self, con, text):
        self.con, self.text, self.cm = con, text, None

    def __enter__(self):
        if self.con is not None and self.con.is_terminal:
            self.cm = self.con.status(self.text)
            self.cm.__enter__()
        return self

    def __exit__(self, *exc):
        if self.cm is not None:
            self.cm.__exit__(*exc)


def _progress_line(con, label):
    """A callback printing 'step N loss L rms E' live (terminal) or every 10 steps (log)."""
    t0 = time.perf_counter()
    best = [math.inf]

    def cb(n, acc, this):
        if math.isfinite(this):
            best[0] = min(best[0], this)
        rms = math.sqrt(2.0 * best[0]) / SCALE * 255 if math.isfinite(best[0]) else float("nan")
        line = (f"  [{label}] step {n:3d}  loss {best[0]:.5g}  this step {this:.5g}  "
                f"rms error {rms:.2f}/255 sRGB  {time.perf_counter() - t0:.1f} s")
        if con.is_terminal:
            con.print(line, end="\r", highlight=False)
        elif n == 1 or n % 10 == 0:
            con.print(line, highlight=False)
    return cb


def print_summary(res: FitResult, con) -> None:
    from rich.table import Table

    r = res.report
    con.print(f"[bold]fit {r['packet_name']}[/bold]: {r['status']} ({res.result}), {res.steps} steps "
              f"({' + '.join(str(x) for x in r['steps_per_level'])}), {res.seconds:.1f} s, solver {r['solver']}")
    t = Table(title="CIEDE2000 mean inside the mask", show_lines=False)
    for c in ("photo", "role", "before", "after"):
        t.add_column(c, justify="right" if c in ("before", "after") else "left")
    for p in res.photos:
        f = lambda x: "-" if x is None else f"{x:.2f}"  # noqa: E731
        t.add_row(p["name"], p["role"], f(p["delta_e2000_mean_before"]), f(p["delta_e2000_mean_after"]))
    con.print(t)
    if res.unconstrained:
        con.print(f"[yellow]unconstrained by these photos (held near the start, check them by eye):[/yellow] {', '.join(res.unconstrained)}")
    if res.out is not None:
        con.print(f"wrote {res.out}")

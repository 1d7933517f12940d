"""Fit material presets to photo packets with optimistix (``lookdev fit``): the driver.

    fit(packet, start, bind=None, params=None, solver="lm", max_steps=40, resolution=1.0, out=None,
        *, quality="draft", coarse=None, progress=True, console=None) -> FitResult

``fit`` runs named steps, each testable without a solve: ``plan_fit`` (inputs, sections,
levels), ``build_levels`` (static data per photo and level), ``visible_slots``,
``make_unknowns`` (fitting.unknowns), ``solve_levels`` (fitting.residual, fitting.solve),
``photo_rows``, ``fitted_presets`` (with fitting.uncertainty) and ``fit_report``; then
fitting.outputs writes the files.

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
  unlike log, bounded in slope near black. ``residual="lab"`` uses CIE L*a*b* with
  CIEDE2000's chroma weight instead (``residual.lab_encode``; measured, not the default:
  README "Fit quality"). Each channel difference ``d`` goes through a
  sqrt-Cauchy transform ``d * sqrt(log1p(u) / u), u = (d / c)^2, c = 0.04`` so the squared
  residual is the Cauchy loss ``c^2 log(1 + (d/c)^2)``: highlights, edges and noise cannot
  dominate. Each photo is weighted by ``1 / sqrt(3 K)`` (K its pixels) so every photo
  counts the same and the loss is a mean, independent of the resolution.
* **Static work once.** ``shading.build_static`` (G-buffers, shadows, thickness, grids)
  runs once per photo and level; each step only re-shades. Each level is a host loop over
  ONE jitted optimistix step (``init`` / ``step`` / ``terminate`` / ``postprocess``, as
  ``optx.least_squares`` runs them): the residual is traced and compiled once per level
  however many steps run, and a second fit of the same problem structure reuses the compiled
  code (``TRACES`` counts traces, ``FitResult.compiles`` per level). The compiled programs
  hold no host callback, so JAX's persistent cache keeps them for the next process; the loop
  prints live progress itself. The final level's Jacobian comes out of the last step's
  solver state (its linearised residual), and each photo's before/after images are one small
  jitted program run twice.
* **Which unknowns.** Every selected key of every slot that some fit-photo pixel (inside the
  mask, fully covered) shows; other slots (a board outside the masks) keep their start values
  and are listed in ``fit.json`` ``not_fitted``. A default fit (``params`` None) adds a second
  scatter lobe (``lobes``, ``unknowns.lobe_start`` where the start lacks ``[scatter2]``) and,
  where the packet has a board, ``bounce.amount`` (``BOUNCE_DEFAULT``); ``fit.json``
  ``extensions`` records them. With ``params``, only the keys it names.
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
  reported in ``degenerate``. Each flagged key gets a reason in ``why_unconstrained``
  (``uncertainty.why_unconstrained``).
* **Products.** ``scatter.amount * pre_tint * post_tint``, all a slot with its own scatter grid
  shows, is fitted as one RGB unknown ``scatter.color`` with the split of
  ``unknowns.split_product`` (amount kept, the start's pre/post ratio kept).
* **Exit status.** ``outputs.fit_status``: 0 when presets are written (step limit included),
  1 only for a missed ``max_delta_e`` / ``max_holdout_delta_e``; in fit.json with its reason.
* **CIEDE2000** (``lookdev.metrics.delta_e2000``, colour-science) is reported at the final
  level inside the photo mask (the report's definition), for fit and holdout photos.
"""
from __future__ import annotations

import concurrent.futures
import dataclasses
import datetime as _dt
import math
import time
from pathlib import Path
from typing import Any, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ..geometry.raster import to_device as dev   # host arrays to the device without an XLA program each
from ..io.errors import LookdevError
from ..io.images import resize_area
from ..io.preset import INF, PARAMS, SPECS, Preset, check_bound_slots, load_preset, with_values
from ..io.units import factor as unit_factor
from .outputs import (FORMAT, FitResult, _mean, _mean_de, _status, _progress_line, _valid_name, _value_out, fit_status,
                      print_summary, write_outputs)
from .residual import (CAUCHY, RESIDUAL_DEFAULT, SCALE, SPACES, TRACES, UNITS, _Args, _PhotoData, check_space, encode,
                       feeds_blur, stack_statics)
from .solve import SOLVERS, STOP_RTOL, STOP_WINDOW, _run_level, final_outputs
from .uncertainty import _uncertainty, why_unconstrained
from .unknowns import (DEFAULT_KEYS, DEFAULT_LOBES, LOBES, PRODUCT_KEY, PRODUCT_KEYS, Z_EXP, Unknown,
                       _flatten, _from_z_np, _offsets, _to_z, _unflatten, lobe_keys, lobe_start, product_start,
                       select_params, split_product)
from .unknowns import (DEFAULT_DEPTH_TINT, DEPTH_COLOR_HI, DEPTH_KEYS, DEPTH_KEYS_FREE, DEPTH_REACHES, depth_start,
                       object_size)

__all__ = ["fit", "FitResult", "FitPlan", "choose_reach", "Unknowns", "plan_fit", "level_settings", "build_levels",
           "visible_slots", "make_unknowns", "solve_levels", "photo_rows", "fitted_presets", "fit_report", "backlit",
           "select_params", "SOLVERS", "TRACES", "DEFAULT_KEYS"]

COVERED = 0.999     # a residual pixel must be fully covered by the render


COARSE_MIN_PX = 320  # the coarse level runs only for photos at least this big (final level)


BACKLIT_COS = -0.3   # light and camera more than ~107 degrees apart, seen from the food


def backlit(photo, centre) -> bool:
    """True when one of ``photo``'s lights (not the dome) or projectors shines from behind the
    food at ``centre`` (3,) toward the camera. Distant lights use their travel direction (packet
    spec); a projector is a pinhole at its position."""
    cam = np.asarray(photo.camera.position, np.float64) - centre
    for L in (*photo.lights, *photo.projectors):
        if L.kind == "dome":
            continue
        if L.kind == "distant":
            to_l = -np.asarray(L.direction, np.float64)
        else:
            to_l = np.asarray(L.position, np.float64) - centre
        if np.dot(to_l, cam) < BACKLIT_COS * np.linalg.norm(to_l) * np.linalg.norm(cam):
            return True
    return False


@dataclasses.dataclass
class PhotoLevel:
    photo: Any
    static: Any                # what the residual shades (a fit photo's at RESIDUAL_SS)
    target_lin: np.ndarray     # (h, w, 3) photo at this level, exposure applied
    mask_fit: np.ndarray       # (h, w) bool residual pixels
    mask_metric: np.ndarray    # (h, w) bool the photo mask (>= 0.5 after resampling)
    exp_index: int
    # the before / after images' static at the level's quality, where it is not ``static`` (a fit
    # photo whose residual samples fewer points); a Future while it is built beside the solve
    image_static: Any = None

    @property
    def images_static(self):
        return self.static if self.image_static is None else self.image_static


BUILD_THREADS = 2   # photos' static data built side by side (numpy and XLA release the GIL)
# Supersamples per axis of the fit photos' residual (None: the quality's, 2 at draft). One sample
# per pixel: the residual's pixels are fully covered, where the 2x2 samples of draft add nothing
# but smoothing of the shading, and every step's Jacobian lanes are a quarter of the work. The
# before / after images and fit.json's errors stay at the quality's supersampling. Measured on
# the nine reference packets (README "Fit quality", *The residual's supersampling*).
RESIDUAL_SS = 1
HOLDOUTS_BESIDE_SOLVE = True   # a one-level fit builds its holdouts' statics on a thread while it solves (False: after it; measured at solve.BEFORE_ON_THREAD)


def residual_settings(settings, residual_ss: int | None):
    """``settings`` with the residual's supersampling (``residual_ss`` per axis; None: as they are)."""
    if residual_ss is None or int(residual_ss) == settings.ss:
        return settings
    if int(residual_ss) < 1:
        raise LookdevError(f"the residual's supersampling must be >= 1, got {residual_ss!r}", key="residual_ss")
    return dataclasses.replace(settings, ss=int(residual_ss))


def level_views(photos, settings, residual_ss: int | None = None, images: bool = True) -> list:
    """Every camera view :func:`build_levels` rasterizes for ``photos`` (same arguments), as
    ``shading.raster_plan`` takes them: each photo's static, a fit photo's images' static where
    its residual samples fewer points, or else the shifted views of its "fully covered" mask."""
    from .. import shading

    fit_settings = residual_settings(settings, residual_ss)
    views = [(ph, fit_settings.ss if ph.role == "fit" else settings.ss) for ph in photos]
    for ph in photos:
        if ph.role == "fit" and fit_settings is not settings:
            views += [(ph, settings.ss)] if images else shading.coverage_views(ph, settings.ss)
    return views


def level_plan(scene, views, presets, settings, scale, keys=()) -> dict:
    """``shading.raster_plan`` of ``views`` (:func:`level_views`, of one level's builds together)
    with the Gummi maps that ``presets`` and ``keys`` switch on."""
    from .. import shading

    terms = shading.used_terms(presets) | shading.terms_of_keys(keys)
    return shading.raster_plan(scene, views, scale, settings.gummi_res if "gummi" in terms else None)


def build_levels(pk, scene, photos, presets, settings, scale, max_distance, exp_index, keys=(),
                 residual_ss: int | None = None, images: bool = True, raster_items: dict | None = None) -> list[PhotoLevel]:
    """Static data, the photo and its masks at one level, for each of ``photos`` (two threads):
    the optional terms and scatter lobes the presets use, and those fitting ``keys`` can switch on.
    A fit photo's residual static is built at ``residual_ss`` supersamples (None: ``settings``'),
    and, when that differs and ``images``, its images' static at ``settings`` too (``images``
    False: the caller builds those, ``PhotoLevel.image_static`` stays None). ``raster_items``:
    the level's raster plan, when other builds share it (None: :func:`level_plan` of these views)."""
    from .. import shading
    from ..io.packet import load_photo_and_mask

    terms = shading.used_terms(presets) | shading.terms_of_keys(keys)
    lobes = max(shading.used_lobes(presets), shading.lobes_of_keys(keys))
    fit_settings = residual_settings(settings, residual_ss)

    # every camera view these photos' statics rasterize, and one raster plan for all of them
    if raster_items is None:
        raster_items = level_plan(scene, level_views(photos, settings, residual_ss, images), presets, settings,
                                  scale, keys)

    def static(ph, st_):
        # the images' statics share the packet's card and light layout (one shade program for every photo's
        # images); a residual-only static keeps its photo's own cards (the step shades fit photos only)
        return shading.build_static(pk, scene, ph, presets, st_, scale, max_distance=max_distance, terms=terms,
                                    lobes=lobes, shared_layout=images and st_ is settings, raster_items=raster_items)

    def one(ph):
        own = fit_settings if ph.role == "fit" else settings
        st = static(ph, own)
        shape = (st.height, st.width)
        photo, mask = load_photo_and_mask(pk, ph)   # a RAW file is developed once
        img = resize_area(photo, shape)
        m = resize_area(mask.astype(np.float32), shape)
        cov = shading.coverage(st)
        extra = static(ph, settings) if images and own is not settings else None
        if own is not settings:
            # "fully covered" at the images' supersampling too: one sample per pixel calls a rim
            # pixel covered when its centre is, while the photo there mixes food and background
            cov = np.minimum(cov, shading.coverage(extra) if extra is not None else
                             shading.camera_coverage(scene, ph, scale, settings.ss, raster_items.get(shape)))
        return PhotoLevel(ph, st, img, (m >= COVERED) & (cov >= COVERED), m >= 0.5, exp_index.get(ph.name, -1), extra)

    if len(photos) < 2 or BUILD_THREADS < 2:
        return [one(ph) for ph in photos]
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(BUILD_THREADS) as ex:
        return list(ex.map(one, photos))


@dataclasses.dataclass
class Pending:
    """Photo levels still being built on a thread: ``levels`` a future of their PhotoLevels (in
    ``photos`` order), ``statics`` one future per photo of its StaticPhoto, ``seconds`` the
    build's own time once done."""

    photos: list
    levels: concurrent.futures.Future
    statics: tuple
    seconds: list


def build_levels_later(pk, scene, photos, presets, settings, scale, keys=(), raster_items: dict | None = None) -> Pending:
    """:func:`build_levels` of ``photos`` on a thread, so a one-level fit's holdout photos (the
    solve never reads them) are built while the fit photos' solve traces and compiles."""
    pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="lookdev-holdouts")
    secs: list = []

    def run():
        t = time.perf_counter()
        out = build_levels(pk, scene, photos, presets, settings, scale, None, {}, keys, raster_items=raster_items)
        secs.append(time.perf_counter() - t)
        return out

    levels = pool.submit(run)
    pool.shutdown(wait=False)
    statics = []
    for i in range(len(photos)):
        f: concurrent.futures.Future = concurrent.futures.Future()
        levels.add_done_callback(lambda lv, f=f, i=i: f.set_exception(lv.exception()) if lv.exception() is not None
                                 else f.set_result(lv.result()[i].static))
        statics.append(f)
    return Pending(list(photos), levels, tuple(statics), secs)


_encode_jit = jax.jit(encode, static_argnums=1)


def _make_args(levels: list[PhotoLevel], base: dict, vars_: list, n_exp: int, lo, hi, is_log, z_ref,
               splits=(), space: str = RESIDUAL_DEFAULT) -> _Args:
    fits = [pl for pl in levels if pl.photo.role == "fit"]
    data, idxs = [], []
    for pl in fits:
        idx = np.flatnonzero(pl.mask_fit.reshape(-1)).astype(np.int32)
        if len(idx) == 0:
            raise LookdevError("no pixel of this fit photo is both inside its mask and covered by the food",
                               file=pl.photo.file, key=f"{pl.photo.key}.mask")
        idxs.append(idx)
    # encoded by XLA like the renders it is compared with (numpy's pow differs in the last bit), all
    # fit photos in one jitted program: op by op, each photo's pixel count compiled six tiny
    # programs (~1 s of every empty-cache fit, issue 14)
    lin = np.concatenate([pl.target_lin.reshape(-1, 3)[idx] for pl, idx in zip(fits, idxs)]).astype(np.float32)
    tgts = np.split(np.asarray(_encode_jit(dev(lin, np.float32), space), np.float32),
                    np.cumsum([len(i) for i in idxs])[:-1])
    for pl, idx, tgt in zip(fits, idxs, tgts):
        w = SCALE / math.sqrt(3.0 * len(idx) * len(fits))
        data.append(_PhotoData(pl.static, dev(idx), dev(tgt), dev(w, np.float32), pl.exp_index))
    all_slots = levels[0].static.slot_names
    keys: dict[str, tuple[list, list]] = {}
    for i, v in enumerate(vars_):
        if v.key in PRODUCT_KEYS:   # routed to pre/post_tint by split_product (residual._params)
            continue
        zp, fl = keys.setdefault(v.key, ([], []))
        zp.append(i)
        fl.append(all_slots.index(v.slot) * SPECS[v.key].size + max(v.comp, 0))
    statics = [pl.static for pl in fits]
    # Jacobian groups (residual._data_residual): what feeds a blur, then the rest and the
    # exposures; a product (SEC.color) feeds a blur as its pre_tint does
    grp = [0 if feeds_blur(PRODUCT_KEYS[v.key][1] if v.key in PRODUCT_KEYS else v.key, all_slots.index(v.slot),
                           statics) else 1 for v in vars_] + [1] * n_exp
    loc, counts = [], [0, 0]
    for g in grp:
        loc.append((g, counts[g]))
        counts[g] += 1
    stacked = stack_statics(statics)
    return _Args(base={k: dev(v, np.float32) for k, v in base.items()},
                 lo=dev(lo, np.float32), hi=dev(hi, np.float32), is_log=dev(is_log),
                 z_ref=dev(z_ref, np.float32), photos=tuple(data),
                 keys=tuple((k, tuple(zp), tuple(fl)) for k, (zp, fl) in keys.items()), loc=tuple(loc),
                 groups=tuple(tuple(i for i, g in enumerate(grp) if g == k) for k in (0, 1)),
                 split=tuple((zi, all_slots.index(vars_[zi].slot) * 3 + vars_[zi].comp, vars_[zi].key.split(".")[0])
                             for zi, *_ in splits),
                 split_k=dev(np.asarray([[kp, kq] for *_, kp, kq in splits], np.float32).reshape(-1, 2)), space=space,
                 stack_index=tuple(i for i, _ in stacked), stacks=tuple(st for _, st in stacked))


def _as_preset(p) -> Preset:
    return p if isinstance(p, Preset) else load_preset(p)


# --------------------------------------------------------------------------- the steps


@dataclasses.dataclass
class FitPlan:
    """Checked inputs of a fit (``plan_fit``): the packet, its scene, the keys, each slot's start
    preset and working preset (fitted sections switched on, packet units), the coarse-to-fine
    scales, and warnings."""

    packet: Any
    scene: Any
    keys: tuple[str, ...]
    slots: tuple[str, ...]
    starts: dict[str, Preset]
    work: dict[str, Preset]
    fit_photos: list
    scales: list[float]
    inputs: tuple[Path, ...]
    out: Path | None
    warnings: list[str]
    # which issue-13 extensions this fit uses (fit.json "extensions"): lobes, their start, bounce
    extensions: dict = dataclasses.field(default_factory=dict)


BOUNCE_START = 0.5   # bounce.amount a default fit starts from where the start preset has no [bounce]
BOUNCE_DEFAULT = True   # does a default fit of a packet with a board fit bounce.amount (README "Fit quality")


def plan_fit(packet, start, bind=None, params=None, solver: str = "lm", max_steps: int = 40, resolution: float = 1.0,
             out=None, coarse: bool | None = None, cache=None, lobes: int | None = None,
             bounce: bool | None = None, depth_tint: bool | None = None, depth_reach: str = "bounded") -> FitPlan:
    """Validate the inputs, switch on fitted sections absent in a start preset (their defaults),
    choose the levels (a 0.5x level first when ``coarse``, or for photos of COARSE_MIN_PX or
    more when None) and warn when no fit photo is backlit. No static data, no solve.

    ``lobes`` (1 to 3): scatter lobes fitted; None means ``DEFAULT_LOBES`` for the default keys
    (``params`` None) and 1 with ``params``. An extra lobe a start preset lacks starts from
    ``unknowns.lobe_start``. ``bounce``: fit ``bounce.amount`` (start ``BOUNCE_START`` where the
    start preset has no ``[bounce]``); None means: when ``BOUNCE_DEFAULT``, ``params`` is None, the
    packet has an open mesh and does not say ``bounce = false``. ``depth_tint``: fit the view-depth
    tint (``depth_tint.amount``, ``.color``), from ``unknowns.depth_start`` (reach tied to the object's
    size, colour bounded) where the start preset has no ``[depth_tint]``; None means: when
    ``DEFAULT_DEPTH_TINT`` and ``params`` is None. ``depth_reach``: "bounded" (that colour bound,
    the default) or "free" (``amount`` held at 1, the colour over its whole range; a start
    preset's own ``[depth_tint]`` keeps its amount too), fit.json ``extensions.depth_reach``."""
    from ..io.packet import Packet, load_packet
    from ..tools.rendering import RenderCache

    if solver not in SOLVERS:
        raise LookdevError(f"unknown solver {solver!r} ({' | '.join(SOLVERS)})", key="--solver")
    if not max_steps or max_steps < 1:
        raise LookdevError("--max-steps must be at least 1", key="--max-steps")
    if not (resolution > 0):
        raise LookdevError("--resolution must be positive", key="--resolution")
    pk = packet if isinstance(packet, Packet) else load_packet(packet)
    keys = select_params(params)
    if lobes is None:
        lobes = DEFAULT_LOBES if params is None else 1
    if lobes not in (1, 2, 3):
        raise LookdevError(f"--lobes must be 1, 2 or 3, got {lobes}", key="--lobes")
    keys += tuple(k for k in lobe_keys(lobes) if k not in keys)
    bind = dict(bind or {})
    check_bound_slots(bind, pk)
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
    scene = (cache or RenderCache()).scene(pk)
    if bounce is None:
        bounce = BOUNCE_DEFAULT and params is None and pk.bounce and any(not o.closed for o in scene.objects)
    if bounce and "bounce.amount" not in keys:
        keys += ("bounce.amount",)
    if depth_reach not in DEPTH_REACHES:
        raise LookdevError(f"must be one of {', '.join(DEPTH_REACHES)}, got {depth_reach!r}", key="--depth-reach")
    if depth_reach == "auto":   # fit() runs a bounded and a free plan and chooses (_fit_reach_auto)
        raise LookdevError("a fit plan's reach is bounded or free; auto is fit()'s choice between two fits",
                           key="--depth-reach")
    if depth_tint is None:
        depth_tint = DEFAULT_DEPTH_TINT and params is None
    if depth_tint:
        keys += tuple(k for k in (DEPTH_KEYS_FREE if depth_reach == "free" else DEPTH_KEYS) if k not in keys)
    depth_from: dict[str, str] = {}
    work: dict[str, Preset] = {}
    lobe_from: dict[str, dict[str, str]] = {}
    for s in slots:
        p = starts[s]
        add = {}
        for sec in LOBES[1:lobes]:   # an extra lobe the start lacks: the documented start rule
            if sec not in p.sections:
                add.update(lobe_start(sec, float(p.values["scatter.distance"])))
            lobe_from.setdefault(s, {})[sec] = "start preset" if sec in p.sections else "unknowns.lobe_start"
        if bounce and "bounce" not in p.sections:
            add["bounce.amount"] = BOUNCE_START
        size = object_size(scene, s) if depth_tint else None
        if size is not None:   # the default start: reach tied to the food's size (unknowns.depth_start)
            if "depth_tint" in p.sections:
                depth_from[s] = "start preset"
            else:
                add.update(depth_start(size * unit_factor(pk.units, p.units), depth_reach))
                depth_from[s] = "unknowns.depth_start"
        p = with_values(p, add) if add else p
        turn_on = {SPECS[k].section for k in keys} - set(p.sections)
        vals = {q.key: q.default for q in PARAMS if q.section in turn_on}
        work[s] = with_values(p, vals) if vals else p
    small = min(min(p.height, p.width) for p in fit_photos) * resolution
    two = (small >= COARSE_MIN_PX) if coarse is None else bool(coarse) and small * 0.5 >= 8
    scales = [0.5 * resolution, resolution] if two else [resolution]
    warnings = []
    food = [o for o in scene.objects if o.closed] or list(scene.objects)
    V = np.concatenate([o.vertices for o in food])
    centre = 0.5 * (V.min(0) + V.max(0))
    if any(k.split(".")[0] in ("scatter", "scatter2", "scatter3", "gummi") for k in keys) and not any(backlit(ph, centre) for ph in fit_photos):
        # measured on potato-sphere: fitting two front-lit photos left the backlit holdout at
        # CIEDE2000 8.5 (scatter and Gummi came out unconstrained); with one backlit fit photo, 1.9
        warnings.append("no fit photo is backlit: scatter and Gummi (translucency) are barely constrained; "
                        "add a photo lit from behind the food for a preset that holds up in backlight")
    ext = {"lobes": lobes, "lobe_start": lobe_from if lobes > 1 else {},
           "bounce": bool(bounce and "bounce.amount" in keys), "depth_tint": depth_from,
           "depth_reach": depth_reach if "unknowns.depth_start" in depth_from.values() else None}
    return FitPlan(pk, scene, keys, slots, starts, work, fit_photos, scales, inputs, out, warnings, ext)


def level_settings(quality, last: bool):
    """RenderSettings of a level: ``quality``'s, with ss <= 2 and a 48-voxel grid before the last."""
    from ..shading import RenderSettings

    st = RenderSettings.named(quality)
    if not last:  # early steps are cheap: fewer supersamples and a coarser scatter grid
        st = dataclasses.replace(st, ss=min(st.ss, 2), grid=min(st.grid, 48))
    return st


def visible_slots(levels: list[PhotoLevel]) -> set[str]:
    """Slots some fit-photo pixel (inside its mask, fully covered) shows at this level."""
    from ..shading import real_points

    seen = set()
    for pl in levels:
        if pl.photo.role == "fit":
            st = pl.static
            n = real_points(st)
            on = pl.mask_fit.reshape(-1)[np.asarray(st.pix)[:n]]
            seen |= {st.slot_names[i] for i in np.unique(np.asarray(st.slot)[:n][on])}
    return seen


@dataclasses.dataclass
class Unknowns:
    """The fitted scalars: ``vars`` (Unknown per z entry before the exposures), their ranges, where
    each sits in the flat parameter vector ``theta0`` (``var_idx``), the start ``z0`` (exposures
    last, 0 stops) and ``exp_index`` (photo name -> its exposure's z index)."""

    vars: list[Unknown]
    lo: np.ndarray
    hi: np.ndarray
    is_log: np.ndarray
    var_idx: list[int]
    theta0: np.ndarray
    z0: np.ndarray
    exp_index: dict[str, int]
    unseen: list[str]
    # PRODUCT_KEY unknowns (var_idx -1): (z index, theta index of pre_tint[c], of post_tint[c],
    # k_pre, k_post) of unknowns.split_product, and slot -> why its three keys stay separate
    splits: list = dataclasses.field(default_factory=list)
    separate: dict = dataclasses.field(default_factory=dict)

    def params_at(self, z, n_slots: int) -> dict:
        """key -> (S,) | (S,3) parameter values (packet units) at z (split products included)."""
        theta = self.theta0.copy()
        vals = _from_z_np(np.asarray(z)[:len(self.vars)], self.lo, self.hi, self.is_log)
        direct = [i for i, t in enumerate(self.var_idx) if t >= 0]
        theta[np.asarray([self.var_idx[i] for i in direct], int)] = vals[direct]
        for zi, ti_pre, ti_post, k_pre, k_post in self.splits:
            theta[ti_pre], theta[ti_post] = split_product(vals[zi], k_pre, k_post)
        return _unflatten(theta, n_slots)


def make_unknowns(plan: FitPlan, seen: set[str]) -> Unknowns:
    """One Unknown per selected key (and RGB channel) of every slot in ``seen``, plus one exposure
    per fit photo marked exposure_uncertain; z0 from the working presets. Where the keys hold
    scatter.amount, pre_tint and post_tint, a slot with its own scatter grid gets the three
    channels of :data:`~lookdev.fitting.unknowns.PRODUCT_KEY` in their place (the split rule of
    ``unknowns.split_product``); an extra lobe's ``SEC.amount``, ``pre_tint``, ``post_tint`` become
    ``SEC.color`` by the same rule (``unknowns.PRODUCT_KEYS``). ``separate`` says why a slot keeps
    the three keys (key ``slot`` for lobe 1, ``slot/SEC.color`` for the extra lobes)."""
    pk, slots = plan.packet, plan.slots
    unseen = [s for s in slots if s not in seen]
    vars_: list[Unknown] = []
    offs = _offsets(len(slots))
    var_idx = []
    vals_pk = {s: {k: np.asarray(v, np.float32) for k, v in plan.work[s].converted(pk.units).values.items()}
               for s in slots}
    theta0 = _flatten(vals_pk, slots)
    grouped = {s for g in getattr(pk, "scatter_groups", ()) if len(g) > 1 for s in g}
    splits, separate, starts = [], {}, []
    for si, s in enumerate(slots):
        if s in unseen:
            continue
        prods = {}   # product key -> (c0, c_hi) for the lobes fitted as one colour
        for pkey, of in PRODUCT_KEYS.items():
            if not all(k in plan.keys for k in of):
                continue
            prod = product_start(float(vals_pk[s][of[0]]), vals_pk[s][of[1]], vals_pk[s][of[2]])
            why = None
            if s in grouped:
                why = ("shares a scatter group: its pre_tint lights the other slots' pixels, so the three "
                       "keys are fitted separately")
            elif prod is None:
                why = f"a start value of {of[0]}, {of[1].split('.')[1]} or {of[2].split('.')[1]} is 0: no split ratio to keep"
            if why is None:
                prods[pkey] = prod
            elif pkey == PRODUCT_KEY:
                separate[s] = why
            else:
                separate.setdefault(f"{s}/{pkey}", why)
        in_prod = {k: pkey for pkey in prods for k in PRODUCT_KEYS[pkey]}
        for k in plan.keys:
            if k in in_prod:
                pkey = in_prod[k]
                sec = pkey.split(".")[0]
                if k == PRODUCT_KEYS[pkey][0]:   # the product's three channels take the three keys' place
                    c0, c_hi = prods[pkey]
                    for c in range(3):
                        pre_i = offs[f"{sec}.pre_tint"][0] + si * 3 + c
                        post_i = offs[f"{sec}.post_tint"][0] + si * 3 + c
                        sq = math.sqrt(c0[c])
                        splits.append((len(vars_), pre_i, post_i, float(theta0[pre_i]) / sq, float(theta0[post_i]) / sq))
                        vars_.append(Unknown(s, pkey, c, 0.0, float(c_hi[c]), False))
                        var_idx.append(-1)
                        starts.append(float(c0[c]))
                continue
            sp = SPECS[k]
            hi = sp.hi
            if (k == "depth_tint.color" and plan.extensions.get("depth_tint", {}).get(s) == "unknowns.depth_start"
                    and plan.extensions.get("depth_reach") != "free"):
                hi = DEPTH_COLOR_HI   # reach <= depth_tint.distance: no colour change over the whole body
            for c in (range(3) if sp.size == 3 else [-1]):
                is_log = sp.hi == INF
                vars_.append(Unknown(s, k, c, sp.lo, sp.lo + 1.0 if is_log else hi, is_log))
                off, size = offs[k]
                var_idx.append(off + si * size + max(c, 0))
                starts.append(float(theta0[var_idx[-1]]))
    lo = np.array([v.lo for v in vars_], np.float64)
    hi = np.array([v.hi for v in vars_], np.float64)
    is_log = np.array([v.log for v in vars_], bool)
    z0 = np.array([_to_z(v0, v) for v0, v in zip(starts, vars_)], np.float64)
    exp_photos = [ph.name for ph in plan.fit_photos if ph.exposure_uncertain]
    exp_index = {name: len(vars_) + i for i, name in enumerate(exp_photos)}
    z = np.concatenate([z0, np.zeros(len(exp_photos))]).astype(np.float32)
    return Unknowns(vars_, lo, hi, is_log, var_idx, theta0, z, exp_index, unseen, splits, separate)


@dataclasses.dataclass
class Solved:
    """What ``solve_levels`` returns: the solution z, each level's run, the final level's photo
    data and residual arguments, the best loss per step with its level, and static-build time."""

    z: np.ndarray
    runs: list
    levels: list[PhotoLevel]
    args: Any
    losses: list[float]
    level_of_step: list[int]
    static_seconds: float
    background_static_seconds: float = 0.0   # holdouts built beside the solve (build_levels_later)


def solve_levels(plan: FitPlan, unk: Unknowns, levels0: list[PhotoLevel], solver: str, max_steps: int, quality,
                 con=None, stop_rtol: float = STOP_RTOL, pending: Pending | None = None,
                 residual: str = RESIDUAL_DEFAULT, residual_ss: int | None = None) -> Solved:
    """One solve per level, each from the previous level's solution; statics of later levels are
    built like ``lookdev render`` builds them for the current values (scatter grid margin).
    ``pending``: level 0's photos still being built (a one-level fit's holdouts); they join the
    final images, in the packet's photo order."""
    pk, slots, scales = plan.packet, plan.slots, plan.scales
    z = unk.z0.copy()
    z_start = unk.z0.copy()
    n_exp = len(unk.exp_index)
    losses, lev_of_step, runs = [], [], []
    levels = args = None
    static_s = later_s = 0.0
    for li, scale in enumerate(scales):
        cur_params = unk.params_at(z, len(slots))
        cur_presets = {s: with_values(plan.work[s].converted(pk.units), {k: np.asarray(cur_params[k][si]) for k in plan.keys})
                       for si, s in enumerate(slots)}
        last = li == len(scales) - 1
        tt = time.perf_counter()
        if li == 0:
            levels = levels0
        else:
            with _status(con, f"level {li}: building static data at {scale:g}x"):
                levels = build_levels(pk, plan.scene, pk.photos if last else plan.fit_photos, cur_presets,
                                      level_settings(quality, last), scale, None, unk.exp_index, plan.keys,
                                      residual_ss, images=last)
        static_s += time.perf_counter() - tt
        args = _make_args(levels, cur_params, unk.vars, n_exp, unk.lo, unk.hi, unk.is_log, z_start, unk.splits,
                          residual)
        label = f"{scale:g}x"
        later = pending if li == 0 and pending is not None else None
        order = [ph.name for ph in pk.photos]
        # the final images in the packet's photo order; the holdouts' from their statics once built
        # (a fit photo's images static may come from ``later`` too: built beside the solve)
        img_later = {ph.name: f for ph, f in zip(later.photos, later.statics)} if later is not None else {}
        both = sorted([(pl.photo.name, img_later.get(pl.photo.name, pl.images_static), pl.exp_index) for pl in levels]
                      + ([(ph.name, f, unk.exp_index.get(ph.name, -1)) for ph, f in zip(later.photos, later.statics)
                          if ph.role != "fit"] if later is not None else []), key=lambda t: order.index(t[0]))
        final = (dev(z_start), tuple(b[1] for b in both), tuple(b[2] for b in both)) if last else None
        run = _run_level(solver, z, args, max_steps, _progress_line(con, label, residual) if con is not None else None, final,
                         stop_rtol)
        if later is not None:
            built = later.levels.result()
            by_name = {pl.photo.name: pl for pl in levels}
            for pl in built:
                if pl.photo.role == "fit":   # only its images static was built there
                    by_name[pl.photo.name].image_static = pl.static
            built = [pl for pl in built if pl.photo.role != "fit"]
            for pl in built:
                pl.exp_index = unk.exp_index.get(pl.photo.name, -1)
            levels = sorted(levels + built, key=lambda pl: order.index(pl.photo.name))
            later_s = later.seconds[0]
        if con is not None:
            con.print(f"  level {label}: {run.steps} steps, {run.result}, loss {run.losses[-1] if run.losses else float('nan'):.4g}, "
                      f"{run.seconds:.1f} s")
        z = run.z
        losses += run.losses
        lev_of_step += [li] * len(run.losses)
        runs.append(run)
    return Solved(z, runs, levels, args, losses, lev_of_step, static_s, later_s)


def final_images(sol: Solved, z_start: np.ndarray):
    """(J, r) in per-pixel mean units and the before / after renders of every final-level photo."""
    statics = tuple(pl.images_static for pl in sol.levels)
    eidx = tuple(pl.exp_index for pl in sol.levels)
    if sol.runs[-1].final is not None:   # computed inside the final solve
        J, r, img_before, img_after = sol.runs[-1].final
    else:                                # the solve fell back to its start: evaluate there
        J, r, img_before, img_after = final_outputs(sol.z, sol.args, z_start, statics, eidx)
    J, r = np.asarray(J) / SCALE, np.asarray(r) / SCALE   # per-pixel mean units (thresholds)
    return J, r, [np.asarray(x) for x in img_before], [np.asarray(x) for x in img_after]


def photo_rows(levels: list[PhotoLevel], img_before, img_after, z, file=None) -> tuple[list[dict], dict]:
    """fit.json's per-photo rows (CIEDE2000 mean inside the mask before / after, pixel counts,
    fitted exposure) and the reference / before / after images by photo name."""
    rows, images = [], {}
    for pl, b, f in zip(levels, img_before, img_after):
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(b))):
            raise LookdevError("the fitted render has non-finite pixels (please report this packet)", file=file,
                               key=pl.photo.key)
        row = {"name": pl.photo.name, "role": pl.photo.role,
               "delta_e2000_mean_before": _mean_de(pl.target_lin, b, pl.mask_metric),
               "delta_e2000_mean_after": _mean_de(pl.target_lin, f, pl.mask_metric),
               "pixels_fit": int(pl.mask_fit.sum()) if pl.photo.role == "fit" else 0,
               "pixels_metric": int(pl.mask_metric.sum())}
        if pl.exp_index >= 0:
            row["exposure_fitted"] = float(Z_EXP * math.tanh(float(z[pl.exp_index]) / Z_EXP))
        rows.append(row)
        images[pl.photo.name] = {"reference": pl.target_lin, "before": b, "after": f}
    return rows, images


def fitted_presets(plan: FitPlan, unk: Unknowns, unc: dict, rows: list[dict], solver: str, result: str, date: str):
    """Per slot: the fitted Preset in its start preset's units (values clamped exactly into
    range, provenance filled), the fitted values and standard errors, and its unconstrained keys.
    Returns (presets, params, stderr, unconstrained by slot, flagged 'slot/key' labels)."""
    pk, vars_ = plan.packet, unk.vars
    fit_after = [p["delta_e2000_mean_after"] for p in rows if p["role"] == "fit" and p["delta_e2000_mean_after"] is not None]
    hold_after = [p["delta_e2000_mean_after"] for p in rows if p["role"] == "holdout" and p["delta_e2000_mean_after"] is not None]
    vals = unc["values"]
    out_presets, out_params, out_stderr, slot_unc = {}, {}, {}, {}
    flagged_labels = []
    for s in plan.slots:
        pv: dict[str, Any] = {}
        se: dict[str, Any] = {}
        fl: list[str] = []
        split_of = {zi: (kp, kq) for zi, _, _, kp, kq in unk.splits}
        for i in [i for i, v in enumerate(vars_) if v.slot == s]:
            v = vars_[i]
            if v.comp < 0:
                pv[v.key] = float(vals[i])
                se[v.key] = float(unc["stderr"][i])
            else:
                pv.setdefault(v.key, [0.0, 0.0, 0.0])[v.comp] = float(vals[i])
                se.setdefault(v.key, [0.0, 0.0, 0.0])[v.comp] = float(unc["stderr"][i])
            if i in split_of:   # the tints of the split rule, their errors by the chain rule
                kp, kq = split_of[i]
                sec = v.key.split(".")[0]
                (pre, post), d = split_product(float(vals[i]), kp, kq), 0.5 * float(unc["stderr"][i]) / math.sqrt(max(float(vals[i]), 1e-12))
                for key, val, k_ in ((f"{sec}.pre_tint", pre, kp), (f"{sec}.post_tint", post, kq)):
                    pv.setdefault(key, [0.0, 0.0, 0.0])[v.comp] = float(val)
                    se.setdefault(key, [0.0, 0.0, 0.0])[v.comp] = k_ * d
            if unc["flagged"][i] and v.key not in fl:
                fl.append(v.key)
        units = plan.starts[s].units
        f = unit_factor(pk.units, units)  # one packet unit in preset units
        if s in unk.unseen:
            # the start itself: plan.work turned on the fitted sections (and a default fit's
            # lobe 2 and bounce starts) for every slot, but this one has no unknowns
            fitted = plan.starts[s]
        else:
            fitted = with_values(plan.work[s].converted(pk.units),
                                 {k: np.asarray(v) for k, v in pv.items() if k not in PRODUCT_KEYS}).converted(units)
        spec_of = lambda k: SPECS[PRODUCT_KEYS[k][1] if k in PRODUCT_KEYS else k]  # noqa: E731 (colour: no length)
        out_params[s] = {k: _value_out(v, spec_of(k), f) for k, v in pv.items()}
        out_stderr[s] = {k: _value_out(v, spec_of(k), f) for k, v in se.items()}
        # the sanitised value written (clamped exactly into range)
        for k in out_params[s]:
            if k not in PRODUCT_KEYS:
                out_params[s][k] = list(fitted.values[k]) if SPECS[k].size == 3 else fitted.values[k]
        slot_unc[s] = fl
        flagged_labels += [f"{s}/{k}" for k in fl]
        start = plan.starts[s]
        prov = {"packet": str(pk.root), "packet_name": pk.name,
                "start": str(start.file) if start.file else start.name, "date": date, "solver": solver,
                "result": result, "fitted": list(pv),
                "delta_e2000_fit_before": _mean([p["delta_e2000_mean_before"] for p in rows if p["role"] == "fit"]),
                "delta_e2000_fit_after": _mean(fit_after), "delta_e2000_holdout_after": _mean(hold_after),
                "unconstrained": fl}
        if s in unk.unseen:
            prov["not_fitted"] = "no fit-photo pixel inside a mask shows this slot; values kept from the start"
        out_presets[s] = dataclasses.replace(
            fitted, name=s if _valid_name(s) else fitted.name,
            description=f"Fitted to packet {pk.name!r} from {prov['start']}", provenance=prov, file=None)
    return out_presets, out_params, out_stderr, slot_unc, flagged_labels


def _seen_extensions(ext: dict, unseen: list[str]) -> dict:
    """``plan.extensions`` less the slots no fit pixel shows: they are written as their start
    (``fitted_presets``), so no lobe or tint started for them."""
    return {k: ({s: v for s, v in val.items() if s not in unseen} if isinstance(val, dict) else val)
            for k, val in ext.items()}


def fit_report(plan: FitPlan, unk: Unknowns, sol: Solved, unc: dict, rows: list[dict], params: dict, stderr: dict,
               slot_unc: dict, flagged: list[str], *, solver: str, max_steps: int, resolution: float, quality,
               date: str, seconds: float, timings: dict, why: dict | None = None, max_delta_e: float | None = None,
               max_holdout_delta_e: float | None = None, residual: str = RESIDUAL_DEFAULT) -> dict:
    """The content of fit.json (format ``lookdev-fit/1``): ``status`` / ``exit_status`` /
    ``reason`` by :func:`~lookdev.fitting.outputs.fit_status`, ``why_unconstrained``
    ('slot/key' -> reason, also per slot) and ``products`` (per slot, the fitted scatter colour
    and its split rule, or why the three keys stayed separate)."""
    pk, slots, runs = plan.packet, plan.slots, sol.runs
    result = runs[-1].result
    converged = result == "successful"
    why = why or {}
    outcome = fit_status(rows, result, max_steps, max_delta_e, max_holdout_delta_e)
    return {
        "format": FORMAT, "packet": str(pk.root), "packet_name": pk.name, "date": date,
        "start": {s: (str(plan.starts[s].file) if plan.starts[s].file else plan.starts[s].name) for s in slots},
        "solver": solver, "max_steps": max_steps, "resolution": resolution, "quality": str(quality),
        "levels": plan.scales, "seconds": seconds, "steps": sum(r_.steps for r_ in runs),
        "steps_per_level": [r_.steps for r_ in runs], "seconds_per_level": [r_.seconds for r_ in runs],
        "result": result, "converged": converged, **outcome,
        "results_per_level": [r_.result for r_ in runs],
        "loss": {"start": sol.losses[0] if sol.losses else None,
                 "final": min((x for x in runs[-1].losses if math.isfinite(x)), default=None)},
        "residual": {"name": residual, "space": SPACES[residual], "robust": f"sqrt-Cauchy, c = {CAUCHY}",
                     "mask": "photo mask AND render coverage >= 0.999", "metric_mask": "photo mask",
                     # supersamples per axis the residual shaded (the fit photos' statics), and the images'
                     "supersampling": max((pl.static.ss for pl in sol.levels if pl.photo.role == "fit"), default=None),
                     "images_supersampling": max((pl.images_static.ss for pl in sol.levels), default=None)},
        "slots": {s: {"params": params[s], "stderr": stderr[s], "unconstrained": slot_unc[s],
                      "why_unconstrained": why.get(s, {}), "fitted": s not in unk.unseen, "preset": f"{s}.toml",
                      **({"products": _products_entry(unk, s)} if _products_entry(unk, s) else {})} for s in slots},
        "not_fitted": unk.unseen, "warnings": plan.warnings, "extensions": _seen_extensions(plan.extensions, unk.unseen),
        "unconstrained": flagged, "degenerate": unc["degenerate"],
        "why_unconstrained": {f"{s}/{k}": r for s in slots for k, r in why.get(s, {}).items()},
        "photos": rows, "compiles": [r_.traces for r_ in runs],
        "singular_values": unc["singular_values"], "timings": timings,
    }


SPLIT_RULE = ("scatter.color = scatter.amount * pre_tint * post_tint per channel is fitted as one unknown; "
              "amount stays at the start, pre_tint = pre0 * sqrt(c / c0), post_tint = post0 * sqrt(c / c0)")


def _products_entry(unk: Unknowns, slot: str) -> dict | None:
    out = {}
    for pkey, of in PRODUCT_KEYS.items():
        why = unk.separate.get(slot if pkey == PRODUCT_KEY else f"{slot}/{pkey}")
        if why is not None:
            out[pkey] = {"fitted": False, "why": why}
        elif any(v.slot == slot and v.key == pkey for v in unk.vars):
            sec = pkey.split(".")[0]
            out[pkey] = {"fitted": True, "of": list(of),
                         "rule": SPLIT_RULE if pkey == PRODUCT_KEY else SPLIT_RULE.replace("scatter.", f"{sec}.")}
    return out or None


def _seen_by_fit_photos(plan: FitPlan, levels: list[PhotoLevel]) -> dict:
    """slot -> which lights of the fit photos reach its residual pixels: a point-like light
    (specular highlights), a Gummi light, and whether any fit photo is backlit."""
    from ..shading import real_points

    back = not any("no fit photo is backlit" in w for w in plan.warnings)
    out = {s: {"point_light": False, "gummi_light": False, "backlit": back} for s in plan.slots}
    for pl in levels:
        if pl.photo.role != "fit":
            continue
        st = pl.static
        n = real_points(st)
        on = pl.mask_fit.reshape(-1)[np.asarray(st.pix)[:n]]
        sl = np.asarray(st.slot)[:n]
        se, ge = np.asarray(st.spec_e)[:n], np.asarray(st.gummi_e)[:n]
        for si, s in enumerate(st.slot_names):
            m = on & (sl == si)
            out[s]["point_light"] |= bool(se.shape[1] and np.any(se[m] > 0))
            out[s]["gummi_light"] |= bool(ge.shape[1] and np.any(ge[m] > 0))
    return out


# --------------------------------------------------------------------------- the fit

def build_level0(pk, plan, quality, residual_ss: int | None = None, con=None) -> tuple[list[PhotoLevel], Pending | None, dict]:
    """The first level's photo levels as :func:`fit` builds them: (levels built now, the
    :class:`Pending` holdouts (and, where the residual samples fewer points than the images, the
    fit photos' images' statics) built beside the solve or None, the raster plan both used).
    ``plan``: the fit's plan (scene, slots, scales, keys); ``quality``: the fit's."""
    one = len(plan.scales) == 1
    photos0 = pk.photos if one else plan.fit_photos
    presets0 = {s: plan.work[s].converted(pk.units) for s in plan.slots}
    # a one-level fit's holdouts are built on a thread while the solve starts (it reads only
    # the fit photos); their statics are the same either way
    beside = one and BUILD_THREADS > 1 and HOLDOUTS_BESIDE_SOLVE
    later = [ph for ph in photos0 if ph.role != "fit"] if beside else []
    if len(later) == len(photos0):
        later = []
    settings0 = level_settings(quality, one)
    # the fit photos' images at the quality's supersampling (their residual's may be fewer): beside
    # the solve too, which needs only the residual's
    images_later = beside and residual_settings(settings0, residual_ss) is not settings0
    now = [ph for ph in photos0 if ph not in later]
    images_now = one and not images_later   # only the final level renders images
    if images_later:
        later += [ph for ph in photos0 if ph.role == "fit"]
    # one raster plan for both builds: their views of every size (the Gummi lights' maps, a fit
    # photo's residual and shifted coverage views, the images') then share one compiled program
    views = level_views(now, settings0, residual_ss, images_now) + (level_views(later, settings0) if later else [])
    raster_items = level_plan(plan.scene, views, presets0, settings0, plan.scales[0], plan.keys)
    with _status(con, f"level 0: building static data at {plan.scales[0]:g}x"):
        levels0 = build_levels(pk, plan.scene, now, presets0, settings0, plan.scales[0], None, {}, plan.keys,
                               residual_ss, images=images_now, raster_items=raster_items)
    pending = build_levels_later(pk, plan.scene, later, presets0, settings0, plan.scales[0],
                                 plan.keys, raster_items) if later else None
    return levels0, pending, raster_items


def fit(packet, start: Preset | str | Path, bind: dict[str, Preset | str | Path] | None = None,
        params: str | Sequence[str] | None = None, solver: str = "lm", max_steps: int = 40, resolution: float = 1.0,
        out: str | Path | None = None, *, quality: str = "draft", coarse: bool | None = None, progress: bool = True,
        console=None, stop_rtol: float = STOP_RTOL, max_delta_e: float | None = None,
        max_holdout_delta_e: float | None = None, lobes: int | None = None,
        bounce: bool | None = None, depth_tint: bool | None = None, depth_reach: str = "bounded",
        residual: str = RESIDUAL_DEFAULT, residual_ss: int | None = RESIDUAL_SS, cache=None,
        _summary: bool = True) -> FitResult:
    """Fit the packet's material slots to its ``fit`` photos, starting from ``start`` (every slot)
    or ``bind[slot]``. Writes SLOT.toml, fit.json, PNGs and loss.png into ``out`` when given.

    ``params``: keys / sections to fit (see :func:`select_params`); ``solver``: lm | gauss-newton |
    bfgs; ``max_steps`` per coarse-to-fine level; ``resolution``: scale of the photos at the final
    level; ``quality``: RenderSettings name for the statics; ``coarse``: run the 0.5x level
    first (True), never (False), or when the photos are at least COARSE_MIN_PX on their short
    side (None, the default); ``stop_rtol``: stop a level once the best loss of the last
    STOP_WINDOW steps improved by less than this share of itself (0: run every step);
    ``max_delta_e`` / ``max_holdout_delta_e``: thresholds on each fit / holdout photo's mean
    CIEDE2000 after the fit (``lookdev report``'s rule); missing one sets ``exit_status`` 1
    (the presets are written all the same). None: not checked. ``lobes`` (1-3) / ``bounce`` /
    ``depth_tint``: the
    issue-13 extensions fitted (:func:`plan_fit`; None: the default rule); fit.json ``extensions``
    says which were used. ``depth_reach``: "bounded" | "free", the fitted tint's reach
    (:func:`plan_fit`), or "auto": both, and the one :func:`choose_reach` picks from the fit
    photos is kept (a second fit). ``residual``: the residual's colour space (``residual.SPACES``:
    "srgb", the default, or "lab"). ``residual_ss``: supersamples per axis of the fit photos'
    residual (:data:`RESIDUAL_SS`; None: the quality's; the images are always at the quality's). ``cache``: a ``tools.rendering.RenderCache`` whose scene the
    fit uses (None: a new one; an auto fit shares one between its fits). ``_summary``: print the
    summary at the end (False for the two fits inside an auto fit, which prints the kept one's).
    """
    if depth_reach == "auto":
        return _fit_reach_auto(packet, start, out, progress, console,
                               dict(bind=bind, params=params, solver=solver, max_steps=max_steps, resolution=resolution,
                                    quality=quality, coarse=coarse, stop_rtol=stop_rtol, max_delta_e=max_delta_e,
                                    max_holdout_delta_e=max_holdout_delta_e, lobes=lobes, bounce=bounce,
                                    depth_tint=depth_tint, residual=residual, residual_ss=residual_ss,
                                    cache=cache))
    check_space(residual)
    t_start = time.perf_counter()
    plan = plan_fit(packet, start, bind, params, solver, max_steps, resolution, out, coarse, cache, lobes=lobes,
                    bounce=bounce, depth_tint=depth_tint, depth_reach=depth_reach)
    pk = plan.packet
    con = console
    if progress and con is None:
        from rich.console import Console

        con = Console(stderr=True)
    for w in plan.warnings:
        if con is not None:
            con.print(f"[yellow]warning:[/yellow] {w}")

    # level 0's statics come first (built for the start values): the slots its fit photos show
    # decide the unknowns. A slot no fit pixel shows (a board outside the masks) keeps its
    # start values instead of adding columns the photos cannot fill.
    tt = time.perf_counter()
    levels0, pending, _ = build_level0(pk, plan, quality, residual_ss, con)
    static_s = time.perf_counter() - tt
    unk = make_unknowns(plan, visible_slots(levels0))
    for pl in levels0:
        pl.exp_index = unk.exp_index.get(pl.photo.name, -1)
    if unk.unseen and con is not None:
        con.print(f"[yellow]not fitted (no fit-photo pixel inside a mask shows them; kept as given):[/yellow] {', '.join(unk.unseen)}")

    if not (stop_rtol >= 0):
        raise LookdevError("--stop-rtol must be >= 0", key="--stop-rtol")
    sol = solve_levels(plan, unk, levels0, solver, max_steps, quality, con, stop_rtol, pending, residual, residual_ss)
    timings = {"static": static_s + sol.static_seconds}
    if pending is not None:
        timings["static_holdouts_beside_solve"] = sol.background_static_seconds
    for scale, run in zip(plan.scales, sol.runs):
        timings[f"solve_{scale:g}x"] = run.seconds

    # uncertainty and the photos' errors at the solution (final level)
    tt = time.perf_counter()
    J, r, img_before, img_after = final_images(sol, unk.z0)
    unc = _uncertainty(J, r, sol.z, unk.vars, unk.lo, unk.hi, unk.is_log)
    timings["uncertainty"] = time.perf_counter() - tt
    rows, images = photo_rows(sol.levels, img_before, img_after, sol.z, file=pk.file)

    result = sol.runs[-1].result
    date = _dt.datetime.now(_dt.timezone.utc).replace(microsecond=0).isoformat()
    presets, out_params, out_stderr, slot_unc, flagged = fitted_presets(plan, unk, unc, rows, solver, result, date)
    at = unk.params_at(sol.z, len(plan.slots))

    def value(slot, key):
        si = plan.slots.index(slot)
        if key in PRODUCT_KEYS:
            a_, pre_, post_ = PRODUCT_KEYS[key]
            return at[a_][si] * at[pre_][si] * at[post_][si]
        return at[key][si]
    why = why_unconstrained(unk.vars, unc, sol.z, value, _seen_by_fit_photos(plan, sol.levels),
                            unit=UNITS[residual].sensitivity)
    report = fit_report(plan, unk, sol, unc, rows, out_params, out_stderr, slot_unc, flagged, solver=solver,
                        max_steps=max_steps, resolution=resolution, quality=quality, date=date,
                        seconds=time.perf_counter() - t_start, timings=timings, why=why, max_delta_e=max_delta_e,
                        max_holdout_delta_e=max_holdout_delta_e, residual=residual)
    report["stopping"] = {"window": STOP_WINDOW, "loss_rtol": float(stop_rtol)}
    res = FitResult(presets, out_params, out_stderr, flagged, unc["degenerate"], result, report["converged"],
                    report["steps"], report["seconds"], sol.losses, sol.level_of_step, rows, report["compiles"], report,
                    images, None, report["exit_status"])
    if plan.out is not None:
        res.out = write_outputs(res, plan.out, plan.inputs, [f"{s:g}x" for s in plan.scales])
        res.report["seconds"] = res.seconds = time.perf_counter() - t_start
    if con is not None and _summary:
        print_summary(res, con)
    return res


def choose_reach(bounded_rows: list[dict], free_rows: list[dict]) -> tuple[str, str]:
    """``--depth-reach auto``'s rule: ("free" | "bounded", why). Free where it is a gain on every
    fit photo: no fit photo's mean CIEDE2000 inside its mask (``delta_e2000_mean_after``) is higher
    than with the bounded reach, and their sum is lower. The holdouts are not looked at (they stay
    a validation). Measured on the nine reference packets (README "See-through media"): it picks
    free on the five see-through media and bounded on potato-sphere, whose key-left photo the free
    reach makes worse (+0.11) while its backlit rim-left holdout would miss (3.24)."""
    b = {r["name"]: r["delta_e2000_mean_after"] for r in bounded_rows if r["role"] == "fit"}
    f = {r["name"]: r["delta_e2000_mean_after"] for r in free_rows if r["role"] == "fit"}
    worse = [n for n in b if not f[n] <= b[n]]   # NaN counts as worse
    if worse:
        return "bounded", "the free reach makes fit photo(s) worse: " + ", ".join(
            f"{n} {b[n]:.3f} -> {f[n]:.3f}" for n in worse)
    if not sum(f.values()) < sum(b.values()):
        return "bounded", "the free reach gains nothing on the fit photos"
    return "free", "the free reach is no worse on any fit photo: " + ", ".join(
        f"{n} {b[n]:.3f} -> {f[n]:.3f}" for n in b)


def _fit_reach_auto(packet, start, out, progress: bool, console, kw: dict) -> FitResult:
    """``fit(..., depth_reach="auto")``: fit with the bounded and the free reach (in that order,
    nothing written), keep the one :func:`choose_reach` picks, write it. fit.json:
    ``extensions.depth_reach`` the chosen reach, ``depth_reach_auto`` the choice, why, both fits'
    fit-photo errors and seconds. Without a tint from ``unknowns.depth_start`` it is one bounded fit."""
    t_start = time.perf_counter()
    if kw["cache"] is None:   # one scene for the check and both fits
        from ..tools.rendering import RenderCache

        kw = dict(kw, cache=RenderCache())
    plan = plan_fit(packet, start, kw["bind"], kw["params"], kw["solver"], kw["max_steps"], kw["resolution"], out,
                    kw["coarse"], kw["cache"], lobes=kw["lobes"], bounce=kw["bounce"], depth_tint=kw["depth_tint"])
    if plan.extensions.get("depth_reach") is None:   # no tint started from the rule: nothing to choose
        return fit(plan.packet, start, out=out, progress=progress, console=console, **kw)
    con = console
    if progress and con is None:
        from rich.console import Console

        con = Console(stderr=True)
    runs = {}
    for i, reach in enumerate(("bounded", "free")):
        if con is not None:
            con.print(f"--depth-reach auto: fit {i + 1} of 2, the {reach} reach")
        runs[reach] = fit(plan.packet, start, out=None, progress=progress, console=con, depth_reach=reach,
                          _summary=False, **kw)
    chosen, why = choose_reach(runs["bounded"].photos, runs["free"].photos)
    res = runs[chosen]
    res.report["extensions"]["depth_reach"] = chosen
    res.report["depth_reach_auto"] = {
        "chosen": chosen, "why": why, "rule": "fitter.choose_reach",
        "fit_photos": {r: {p["name"]: p["delta_e2000_mean_after"] for p in runs[r].photos if p["role"] == "fit"}
                       for r in runs},
        "seconds": {r: runs[r].seconds for r in runs}}
    res.report["seconds"] = res.seconds = time.perf_counter() - t_start   # both fits: what the user waited
    if plan.out is not None:
        res.out = write_outputs(res, plan.out, plan.inputs, [f"{s:g}x" for s in plan.scales])
    if con is not None:
        print_summary(res, con)
        con.print(f"--depth-reach auto: kept the {chosen} reach ({why})")
    return res

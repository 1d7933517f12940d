"""The unknowns of a fit: which preset keys, and the bounded reparametrisation (written once).

Every fitted scalar (one RGB channel of a colour counts as one) lives in an unconstrained
variable ``z``; the renderer sees ``p(z)``, so a fit can never leave a parameter's range or
produce NaN (optimistix has no bounds for least squares): ``[lo, hi]`` ranges use
``p = lo + (hi - lo) * sigmoid(z)``; ``[lo, inf)`` ranges use ``p = lo + exp(20 tanh(z / 20))``
(a log parametrisation, softly clipped to e^+-20 so exp cannot overflow). Fitted photo
exposures are ``6 tanh(z / 6)`` stops.

**Products the photos see as one** (:data:`PRODUCT_KEY`). The first scatter lobe's radiance is
``amount * post_tint * blur(pre_tint * E)`` (course notes ch. 2 section 3; ``shading.model``).
The blur is linear and, for a slot with its own grid, the tints are constant over it, so per
channel only ``c = amount * pre_tint * post_tint`` reaches any pixel: three keys, one colour.
A fit unknown ``scatter.color`` (RGB, not a preset key) is fitted instead of the three, with
the split kept by one rule (:func:`split_product`): ``amount`` stays at the start and
``pre = pre0 sqrt(c / c0)``, ``post = post0 sqrt(c / c0)`` channel-wise (the start's pre/post
ratio kept), ``c0 = amount0 pre0 post0``. ``c`` is bounded to ``[0, c0 min(16/pre0, 16/post0)^2]``
so both tints stay inside their preset range [0, 16]. Where slots share a scatter group,
each slot's pre_tint lights the others' pixels, so the three keys are fitted separately there
(only a group-wide scale of pre against post stays hidden; the fit reports it degenerate).
The extra lobes' products ``scatter2.color`` / ``scatter3.color`` (:data:`PRODUCT_KEYS`) follow
the same rule with the same functions.

**The default second lobe** (issue #13, extension 1; :func:`default_keys`, :func:`lobe_start`).
A default fit has :data:`DEFAULT_LOBES` = 2 scatter lobes: where the start preset has no
``[scatter2]``, the fitter adds one by :func:`lobe_start` (distance ``LOBE_DISTANCE_K`` times
``scatter.distance``, a warm pre tint, a small amount so the product has a ratio) and fits its
product ``scatter2.color`` and ``scatter2.distance``. Physical diffusion profiles are sums of a
few Gaussians, each with its own RGB weight (d'Eon & Luebke 2007, GPU Gems 3 ch. 14); the course
notes' chicken diffuses red about 12 mm and blue about 2 mm, which one lobe cannot show.

**The default view-depth tint** (issue #13, extension 2; :func:`depth_start`). Where the start
preset has no ``[depth_tint]``, a default fit adds it with ``distance`` = ``DEPTH_REACH`` (0.1)
times the food's size (:func:`object_size`) and fits ``amount`` and ``color``, the colour bounded
to ``DEPTH_COLOR_HI`` = 1/e: every channel's reach (where ``T`` falls to 1/e) is then at most a
tenth of the object, so the term thins edges and small pieces and cannot act as a colour change
over the whole body (unbounded it did on potato-sphere: README "Fit quality", where 0.1 and 0.25
are compared). ``depth_reach="free"`` (``lookdev fit --depth-reach free``) holds ``amount`` at 1
(the physical mix of what lies behind and the food) and fits the colour over its whole range
[0, 1]: for media that are see-through over much of their size (the chicken and milk-like
references fit better that way; potato-sphere's backlit holdout gets worse, README "Fit
quality", *See-through media*).
"""
from __future__ import annotations

import dataclasses
import math
from typing import Sequence

import numpy as np

from ..io.errors import LookdevError
from ..io.preset import LOBE_SECTIONS, PARAMS, SECTIONS, SPECS


# every core parameter a photo can show (the list plus the softening distance, the Gummi
# amount, the reflection's IOR and the small specular): measured on the chicken-slab references,
# fitting these too cut the backlit photo's error from 10.1 to 3.7 (they set the grazing sheen).
DEFAULT_KEYS = ("diffuse.color", "diffuse.softening", "diffuse.softening_distance", "scatter.distance",
                "scatter.pre_tint", "scatter.post_tint", "scatter.amount", "scatter.blend", "gummi.falloff",
                "gummi.amount", "reflection.strength", "reflection.softness", "reflection.ior", "specular.strength",
                "specular.roughness")


PRODUCT_KEY = "scatter.color"   # fit unknown (RGB): amount * pre_tint * post_tint of the first lobe


LOBES = LOBE_SECTIONS   # the scatter lobes' sections, lobe order (one list: io.preset's)


#: every lobe's product unknown -> (amount, pre_tint, post_tint) keys it stands for
PRODUCT_KEYS = {f"{sec}.color": (f"{sec}.amount", f"{sec}.pre_tint", f"{sec}.post_tint") for sec in LOBES}


DEFAULT_LOBES = 2   # scatter lobes of a default fit (``--lobes``); measured in README "Fit quality"


# the start rule of an added lobe (lobe_start); chosen on chicken-slab (README "Fit quality")
LOBE_DISTANCE_K = {"scatter2": 1.5, "scatter3": 0.3}
LOBE_PRE_TINT = {"scatter2": (1.0, 0.45, 0.2), "scatter3": (0.3, 0.6, 1.0)}
LOBE_AMOUNT = 0.5


def lobe_keys(lobes: int) -> tuple[str, ...]:
    """The keys of the extra lobes 2..``lobes`` a fit adds (distance and the three product keys)."""
    return tuple(f"{sec}.{n}" for sec in LOBES[1:lobes] for n in ("distance", "pre_tint", "post_tint", "amount"))


def default_keys(lobes: int = DEFAULT_LOBES) -> tuple[str, ...]:
    """The default fitted keys with ``lobes`` scatter lobes (1: :data:`DEFAULT_KEYS`, the seed's)."""
    return DEFAULT_KEYS + lobe_keys(lobes)


def lobe_start(sec: str, scatter_distance: float) -> dict:
    """Start values of an extra lobe ``sec`` ("scatter2" | "scatter3") a start preset lacks, in the
    preset's units: distance ``LOBE_DISTANCE_K[sec] * scatter_distance``, pre_tint
    ``LOBE_PRE_TINT[sec]`` (RGB; lobe 2 warm: red travels far), post_tint white, amount
    ``LOBE_AMOUNT`` (small, not 0, so ``split_product`` has a ratio to keep)."""
    return {f"{sec}.distance": float(LOBE_DISTANCE_K[sec] * scatter_distance),
            f"{sec}.pre_tint": np.asarray(LOBE_PRE_TINT[sec], np.float32),
            f"{sec}.post_tint": np.ones(3, np.float32), f"{sec}.amount": float(LOBE_AMOUNT)}


# the default view-depth tint (issue #13, extension 2; depth_start, README "Fit quality"): a default
# fit adds [depth_tint] where the start preset has none, with its reach tied to the object's size
DEFAULT_DEPTH_TINT = True
DEPTH_REACH = 0.1          # depth_tint.distance = DEPTH_REACH * the slot's object size (object_size)
DEPTH_COLOR_HI = math.exp(-1.0)   # fitted colour bound: T(distance) <= 1/e per channel
DEPTH_START_COLOR = (0.3, 0.15, 0.05)   # red passes furthest: a thin edge turns cool
DEPTH_AMOUNT = 0.5
# depth_reach: colour bounded to DEPTH_COLOR_HI, its full range, or both fitted and one chosen (fitter.choose_reach)
DEPTH_REACHES = ("bounded", "free", "auto")


def object_size(scene, slot: str) -> float | None:
    """The size of ``slot``'s food (packet units): the smallest bounding-box extent of each of its
    closed objects, the least over them (a slab's thickness, a sphere's diameter; of a cluster,
    the smallest piece). None where the slot has no closed object."""
    ext = [float(np.min(np.ptp(np.asarray(o.vertices, np.float64), axis=0)))
           for o in scene.objects if o.slot == slot and o.closed and len(o.vertices)]
    return min(ext) if ext else None


def depth_start(size: float, reach: str = "bounded") -> dict:
    """Start values of ``[depth_tint]`` a start preset lacks (the fit's default), in the units of
    ``size``: ``distance = DEPTH_REACH * size``, colour ``DEPTH_START_COLOR``, amount
    ``DEPTH_AMOUNT``. The fit keeps ``distance`` (only ``-ln(color) / distance`` reaches a pixel)
    and bounds ``color`` to ``DEPTH_COLOR_HI`` (1/e), so every channel's reach (the length over
    which the view path's transmittance falls by 1/e) is at most ``DEPTH_REACH * size``: the term
    can thin the edges and small pieces but not act as a colour change over a body as thick as
    the object (at its size, T <= e^-10). With ``reach="free"`` the amount starts (and stays) at
    ``DEPTH_AMOUNT_FREE`` = 1, the physical mix (``T`` of what lies behind, ``1 - T`` of the food),
    and only the colour is fitted, over [0, 1] (:data:`DEPTH_KEYS_FREE`)."""
    amount = DEPTH_AMOUNT_FREE if reach == "free" else DEPTH_AMOUNT
    return {"depth_tint.amount": float(amount), "depth_tint.distance": float(DEPTH_REACH * size),
            "depth_tint.color": np.asarray(DEPTH_START_COLOR, np.float32)}


DEPTH_KEYS = ("depth_tint.amount", "depth_tint.color")   # the fitted keys of a default [depth_tint]
# --depth-reach free: amount held at 1 (against fitting it, on the nine references: chicken-slab
# 3.04 / 4.01 -> 2.84 / 3.67, the others within 0.03; README "See-through media"), colour over [0, 1]
DEPTH_AMOUNT_FREE = 1.0
DEPTH_KEYS_FREE = ("depth_tint.color",)


TINT_HI = 16.0      # the tints' preset range is [0, 16] (io.preset.PARAMS)


Z_LOG = 20.0        # log-parametrised values stay within exp(+-20) of ``lo``


Z_SIG = 7.0         # starting values are clamped to sigmoid(+-7) of their range


Z_EXP = 6.0         # fitted exposure within +-6 stops


def select_params(spec: str | Sequence[str] | None) -> tuple[str, ...]:
    """Dotted keys to fit from ``--params`` (comma list; a section name means all its fit keys).

    None -> :data:`DEFAULT_KEYS`. Unknown or non-fittable keys raise LookdevError naming --params.
    The extra scatter lobes (``scatter2``, ``scatter3``) are fittable but never in the default
    set: they are fitted only when named here, so a default fit keeps the same unknowns whatever
    the start preset (a start preset's ``[scatter2]`` is then rendered at its given values).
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
class Unknown:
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


def _to_z(v: float, var: Unknown) -> float:
    if var.log:
        x = math.log(max(v - var.lo, 1e-4))
        x = max(min(x, 0.99 * Z_LOG), -0.99 * Z_LOG)
        return Z_LOG * math.atanh(x / Z_LOG)
    u = (v - var.lo) / (var.hi - var.lo)
    s = 1.0 / (1.0 + math.exp(Z_SIG))
    u = min(max(u, s), 1.0 - s)
    return math.log(u / (1.0 - u))


def product_start(amount0: float, pre0, post0):
    """(c0 (3,), c_hi (3,)) of :data:`PRODUCT_KEY` for a start split, or None when some start
    value is 0 (no ratio to keep: the three keys are then fitted separately).

    amount0 scalar; pre0, post0 (3,) RGB tints. c_hi keeps both tints inside [0, TINT_HI] under
    :func:`split_product`."""
    pre0, post0 = np.asarray(pre0, np.float64).reshape(3), np.asarray(post0, np.float64).reshape(3)
    if not (amount0 > 0 and np.all(pre0 > 0) and np.all(post0 > 0)):
        return None
    c0 = amount0 * pre0 * post0
    return c0, c0 * np.minimum(TINT_HI / pre0, TINT_HI / post0) ** 2


def split_product(c, k_pre, k_post, xp=np):
    """The documented split of the scatter colour c (..., 3) into (pre_tint, post_tint):
    ``pre = k_pre sqrt(c)``, ``post = k_post sqrt(c)`` with ``k = tint0 / sqrt(c0)`` from the
    start, so pre/post keeps the start's ratio, amount stays at the start and
    ``amount0 * pre * post == c``. NaN-safe: sqrt of max(c, 1e-12) (c >= 0 by its bounds), so
    the gradient stays finite at c = 0."""
    root = xp.sqrt(xp.maximum(c, 1e-12))
    return k_pre * root, k_post * root


def from_z(z, lo, hi, is_log, xp=np):
    """Parameter values from unconstrained z (the module docstring's map), elementwise.
    xp: numpy (float64 host side) or jax.numpy (inside the residual)."""
    if xp is np:
        sig = lo + (hi - lo) / (1.0 + np.exp(-z))
    else:   # jax's sigmoid keeps a finite gradient far out in z, where exp(-z) overflows float32
        import jax

        sig = lo + (hi - lo) * jax.nn.sigmoid(z)
    lg = lo + xp.exp(Z_LOG * xp.tanh(z / Z_LOG))
    return xp.where(is_log, lg, sig)


def _from_z_np(z: np.ndarray, lo: np.ndarray, hi: np.ndarray, is_log: np.ndarray) -> np.ndarray:
    return from_z(np.asarray(z, np.float64), lo, hi, is_log)


def _dp_dz_np(z, lo, hi, is_log) -> np.ndarray:
    z = np.asarray(z, np.float64)
    s = 1.0 / (1.0 + np.exp(-z))
    t = np.tanh(z / Z_LOG)
    return np.where(is_log, np.exp(Z_LOG * t) * (1 - t * t), (hi - lo) * s * (1 - s))

"""The fit's residual (pure JAX): robust differences of perceptually encoded renders and photos.

Over all ``fit`` photos jointly, at every pixel inside the photo's mask AND fully covered by
the render. The render compared is the premultiplied ``shade`` composited over the photo's
background (``shading.background``: the dome's radiance), as the camera saw it; at fully
covered pixels that adds exactly 0, and the before / after images (``_images``) are the same
composite, so the fit's ΔE over the whole mask compares like with like at edge pixels. Both
are encoded into the residual's colour space (``SPACES``: by default ``srgb``, the sRGB curve;
``lab``, CIE L*a*b* with CIEDE2000's chroma weight, :func:`lab_encode`). Each channel difference ``d`` goes through a sqrt-Cauchy transform so the squared
residual is the Cauchy loss ``c^2 log(1 + (d/c)^2)``, c = 0.04; each photo is weighted by
``1 / sqrt(3 K)`` (K its pixels). A custom JVP materialises the Jacobian in two groups (the
variables that feed a blur, and the rest; one linearisation, one ``vmap`` of it per group), and a weak prior ``3e-3 (z - z_start)`` pins the
directions the photos cannot see.
"""
from __future__ import annotations

from functools import partial
from typing import Any, NamedTuple

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..io.images import srgb_encode
from ..shading.background import composite
from ..tools.metrics import M_BT709_TO_XYZ, WHITE_XYZ_D65, f_CIE1976, lab_from_f
from .unknowns import Z_EXP, from_z, split_product


CAUCHY = 0.04       # robust scale: ~10 8-bit levels in "srgb", ~4 CIEDE2000 units in "lab"


# The residual's colour space (fit(residual=...), fit.json "residual"). "srgb" stays the default,
# by measurement on the nine reference packets (README "Fit quality", *The residual's colour
# space*): "lab" lowers the fit photos' error on eight of them, but four holdouts get worse, two
# by ~0.8-0.9 (opaque-validation, chicken-slab), so it is the TD's choice (`--residual lab`).
SPACES = {
    "lab": "CIE L*a*b* (D65) / 100, chroma C* -> ln(1 + 0.045 C*) / 0.045 (CIEDE2000's S_C)",
    "srgb": "sRGB-encoded linear Rec.709",
}
RESIDUAL_DEFAULT = "srgb"


class SpaceUnits(NamedTuple):
    """How a residual in one of ``SPACES`` reads to a user."""

    label: str          # its name on loss.png's loss axis
    rms_scale: float    # a residual RMS times this, in ``rms_unit``, in the progress lines
    rms_unit: str
    sensitivity: str    # the unit of fit.json's sensitivity reasons (uncertainty.why_unconstrained)


UNITS = {"srgb": SpaceUnits("sRGB", 255.0, "/255 sRGB", "sRGB"),
         "lab": SpaceUnits("CIE Lab", 100.0, " CIE Lab units", "Lab/100")}


def check_space(space: str) -> str:
    """``space`` if it is one of ``SPACES``, else the one-line error naming ``--residual``."""
    if space not in SPACES:
        from ..io.errors import LookdevError

        raise LookdevError(f"unknown residual space {space!r} ({' | '.join(SPACES)})", key="--residual")
    return space


# linear Rec.709 -> XYZ / XYZ_white, as tools.metrics.linear_to_lab divides it
_M_LAB = (M_BT709_TO_XYZ / WHITE_XYZ_D65[:, None]).astype(np.float32)
_S_C = 4.5   # CIEDE2000's S_C = 1 + 0.045 C*, with C* in units of 100 (Sharma, Wu & Dalal 2005)


def lab_encode(v):
    """(..., 3) float32 linear Rec.709 (JAX) -> (..., 3) float32 (L*, a*', b*') / 100, NaN-safe.

    CIE L*a*b* (D65 white, RGB (1, 1, 1) -> L* = 100; negatives count as 0, values above 1
    follow the cube root), the definition ``tools.metrics.linear_to_lab`` scores with, divided
    by 100. Then the chroma C* = |(a*, b*)| is mapped to ``ln(1 + 0.045 C*) / 0.045`` along its
    hue: the integral of CIEDE2000's chroma weight ``1 / S_C``, ``S_C = 1 + 0.045 C*`` (Sharma,
    Wu & Dalal 2005), so a chroma step of a saturated colour counts as CIEDE2000 counts it, not
    as ΔE*ab does (ketchup's red at C* ~ 60 weighs 1/3.7 as much). Hue steps shrink with the
    same factor, close to CIEDE2000's ``S_H = 1 + 0.015 C* T``. Euclidean distances here are then
    about ΔE00 / 100 (``tests/test_residual_space.py``); lightness is ΔL* (S_L ~ 1 near L* 50).
    """
    lab = lab_from_f(f_CIE1976(jnp.maximum(v, 0.0) @ jnp.asarray(_M_LAB.T), jnp), jnp) / 100.0
    L, a, b = lab[..., 0], lab[..., 1], lab[..., 2]
    u = _S_C * jnp.sqrt(a * a + b * b + 1e-12)   # the 1e-12: a finite derivative at grey
    k = jnp.where(u < 1e-4, 1.0 - 0.5 * u, jnp.log1p(u) / jnp.maximum(u, 1e-4))
    return jnp.stack([L, a * k, b * k], axis=-1).astype(jnp.float32)


def encode(v, space: str):
    """(..., 3) linear Rec.709 (JAX) -> the residual's colour space ``space`` (``SPACES``), float32."""
    return lab_encode(v) if check_space(space) == "lab" else srgb_encode(v, clip=False)


# Keys whose tangents pass through a scatter / softening blur (see _data_residual): the blur
# distances always (each feeds one blur: its lobe's, or the softening pass, of its slot's grid); a
# lobe's pre_tint only where its slot shares a grid with another slot (on a grid of its own the
# tint is applied after the blur, shading.model._blurs); bounce.amount and diffuse.color where a
# grid has bounce light (it is added to every blur's input there).
BLUR_KEYS = ("scatter.distance", "diffuse.softening_distance", "scatter2.distance", "scatter3.distance")
SHARED_GRID_KEYS = ("scatter.pre_tint", "scatter2.pre_tint", "scatter3.pre_tint")
BOUNCE_KEYS = ("bounce.amount", "diffuse.color")


def feeds_blur(key: str, slot: int, statics) -> bool:
    """Whether the fitted ``key`` of slot index ``slot`` reaches a blur's input or distance in
    any of ``statics`` (shading.StaticPhoto), as ``shading.model._blurs`` computes it."""
    if key in BLUR_KEYS:
        return True
    groups = [g for st in statics for g in st.groups]
    if key in SHARED_GRID_KEYS:
        return any(len(g.slots) > 1 and slot in g.slots for g in groups)
    return key in BOUNCE_KEYS and any(g.bounce_e is not None for g in groups)


PRIOR = 3e-3   # weak pull toward the start in z: pins directions the photos do not see


SCALE = 30.0   # residual scale: keeps J^T J >> the solver's initial damping (1), else LM stops early


# Incremented only while jax traces (= compiles). Process-wide on purpose: the compiled
# programs are shared by every fit in the process, and this counts how often they are built.
TRACES = {"solve": 0, "jacobian": 0, "images": 0, "residual": 0}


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
    target: jax.Array         # (K,3) f32 photo in the residual's space (_Args.space)
    weight: jax.Array         # () f32, SCALE / sqrt(3K * n_photos)
    exp_index: int = eqx.field(static=True)   # index into z of this photo's exposure, -1 none


class _Args(eqx.Module):
    """Everything the residual needs besides z. Static metadata (tuples) routes z to parameters:

    keys: ((key, z positions, flat positions in the (S, size) stacked array), ...);
    loc: per z index (group, index within the group); ``groups``: the z indices of each group,
    in order: those that feed a scatter / softening blur (``feeds_blur``), then all the others
    and the exposures (``fitter._make_args``).
    """

    base: dict                # key -> (S,) | (S,3) f32 stacked values (unfitted keys stay at these)
    lo: jax.Array             # (n,) per fitted scalar
    hi: jax.Array
    is_log: jax.Array
    z_ref: jax.Array          # (N,) prior centre (the start)
    photos: tuple
    keys: tuple = eqx.field(static=True)
    loc: tuple = eqx.field(static=True)
    groups: tuple = eqx.field(static=True)
    # PRODUCT_KEYS unknowns: (z position, flat position in the (S, 3) tints, lobe section) each,
    # and their (n, 2) split_product coefficients (k_pre, k_post); empty when no product is fitted
    split: tuple = eqx.field(static=True, default=())
    split_k: Any = None
    space: str = eqx.field(static=True, default=RESIDUAL_DEFAULT)   # SPACES
    # the photos' statics of one structure, stacked once (stack_statics): their photo indices, and
    # the stacked statics (the step shades those, the photos' own statics stay for everything else)
    stack_index: tuple = eqx.field(static=True, default=())
    stacks: tuple = ()


def _values(zs, a: _Args) -> tuple:
    """Each group's parameter values, ``from_z`` of its z in one vectorised map per group (the
    exposures, z positions >= ``len(a.lo)``, come last in every group and are left out). One map
    per group instead of one per key keeps the step's program small: the per-key maps, gathers
    and scatters were ~900 of the shade graph's 2,320 operations (issue 14)."""
    n = a.lo.shape[0]
    out = []
    for g, idx in enumerate(a.groups):
        sel = np.array([p for p in idx if p < n], np.int32)
        if len(sel) == 0:
            out.append(None)
            continue
        zg = zs[g] if len(sel) == len(idx) else zs[g][:len(sel)]
        out.append(from_z(zg, a.lo[sel], a.hi[sel], a.is_log[sel], jnp))
    return tuple(out)


def _take(vals, a: _Args, zpos):
    """The values at the z positions ``zpos`` from the groups' values ``vals`` (:func:`_values`).
    A key whose positions lie in one group reads only that group, so the tangents of the others
    stay out of it (what makes the custom JVP's per-group Jacobians cheap)."""
    gs = [a.loc[p][0] for p in zpos]
    if all(g == gs[0] for g in gs):
        return vals[gs[0]][np.array([a.loc[p][1] for p in zpos])]
    parts, order = [], []
    for g in dict.fromkeys(gs):
        sel = [i for i, gi in enumerate(gs) if gi == g]
        parts.append(vals[g][np.array([a.loc[zpos[i]][1] for i in sel])])
        order += sel
    return jnp.concatenate(parts)[np.argsort(np.array(order))]


def _sources(base, flat) -> np.ndarray:
    """(base.size,) int: for each flat entry of ``base``, its index in ``flat``, or -1 (kept)."""
    src = np.full(int(np.prod(base.shape)), -1, np.int64)
    src[np.asarray(flat, np.int64)] = np.arange(len(flat))
    return src


def _placed(base, src, got):
    """``base`` with the entries where ``src >= 0`` taken from ``got`` (base.size,): a select
    (fused into what reads it) rather than a scatter."""
    new = got if np.all(src >= 0) else jnp.where(src >= 0, got, base.reshape(-1))
    return new.reshape(base.shape)


def _params(zs, a: _Args) -> dict:
    """Stacked shading parameters (key -> (S,) | (S,3)) from the variable groups ``zs``."""
    out = dict(a.base)
    vals = _values(zs, a)
    for key, zpos, flat in a.keys:
        src = _sources(out[key], flat)
        # every entry's z position (kept entries read the first; the select drops them): one gather
        out[key] = _placed(out[key], src, _take(vals, a, [zpos[j] for j in np.maximum(src, 0)]))
    # SEC.color -> SEC.pre_tint, SEC.post_tint per lobe (unknowns.split_product)
    for sec in dict.fromkeys(x[2] for x in a.split):
        rows = np.array([i for i, x in enumerate(a.split) if x[2] == sec])
        zpos = [int(a.split[i][0]) for i in rows]
        flat = [int(a.split[i][1]) for i in rows]
        pre, post = split_product(_take(vals, a, zpos), a.split_k[rows, 0], a.split_k[rows, 1], jnp)
        for key, v in ((f"{sec}.pre_tint", pre), (f"{sec}.post_tint", post)):
            src = _sources(out[key], flat)
            out[key] = _placed(out[key], src, v[np.maximum(src, 0)])
    return out


def _exposure(zs, a: _Args, exp_index: int):
    if exp_index < 0:
        return 1.0
    g, i = a.loc[exp_index]
    return jnp.exp2(Z_EXP * jnp.tanh(zs[g][i] / Z_EXP))


def _split(z, a: _Args) -> tuple:
    """z (N,) into its groups (one array each, ``a.groups`` order)."""
    return tuple(z[np.array(g, np.int32)] for g in a.groups)


def _data(zs, a: _Args):
    """(m,) data residual over the fit photos (robust, in ``a.space``, weighted); ``zs`` z by group."""
    params = _params(zs, a)
    rs = []
    for ph, img in zip(a.photos, _renders(params, [ph.static for ph in a.photos], tuple(zip(a.stack_index, a.stacks)))):
        pred = img.reshape(-1, 3)[ph.idx] * _exposure(zs, a, ph.exp_index)
        d = encode(pred, a.space) - ph.target
        rs.append((robust(d) * ph.weight).reshape(-1))
    return jnp.concatenate(rs)


def _structure(st) -> tuple:
    """What a traced ``shade`` of ``st`` depends on: its tree structure (static fields included)
    and every leaf's shape and dtype."""
    leaves, treedef = jax.tree_util.tree_flatten(st)
    return treedef, tuple((np.shape(x), str(x.dtype)) for x in leaves)


def stack_statics(statics: list) -> tuple:
    """((photo indices, their statics stacked leaf by leaf), ...) for each structure
    (:func:`_structure`) that two or more of ``statics`` share, in first-appearance order.
    ``fitter._make_args`` stacks the fit photos' statics once, so the step program reads them
    stacked instead of stacking ~50 arrays in every step."""
    groups: dict = {}
    for i, st in enumerate(statics):
        groups.setdefault(_structure(st), []).append(i)

    def stack(*xs):   # on the host, when not traced: jnp.stack would compile a program per leaf shape
        if any(isinstance(x, jax.core.Tracer) for x in xs):
            return jnp.stack(xs)
        return jax.device_put(np.stack([np.asarray(x) for x in xs]))

    return tuple((tuple(idx), jax.tree_util.tree_map(stack, *[statics[i] for i in idx]))
                 for idx in groups.values() if len(idx) > 1)


def _renders(params: dict, statics: list, stacked: tuple | None = None) -> list:
    """Each static's (H, W, 3) render over what the camera sees behind it (edge pixels mix both,
    like the photo). Statics of one structure (the photos of a packet mostly are: their shaded
    points are padded to one size bucket, ``shading.static.pad_points``) are stacked and shaded by
    one ``jax.vmap``, so the fit's step program holds one copy of the shade graph for them instead
    of one per photo (half the step's XLA compile for two fit photos). Each photo's maths is the
    same either way. ``stacked``: :func:`stack_statics` of ``statics``, when already made (None:
    stacked here)."""
    from .. import shading

    def one(st):
        return composite(shading.shade(params, st), st.behind)

    out: list = [None] * len(statics)
    for idx, st in (stack_statics(statics) if stacked is None else stacked):
        imgs = jax.vmap(one)(st)
        for j, i in enumerate(idx):
            out[i] = imgs[j]
    return [one(st) if img is None else img for st, img in zip(statics, out)]


class _Hold:
    """Identity-hashed holder of non-array leaves (the static half of _Args for custom_jvp, a
    solver state's functions for the step loop): jit sees one object, not their contents."""

    def __init__(self, v):
        self.v = v


def _data_residual(z, a: _Args):
    """The data residual with a Jacobian-materialising JVP rule.

    Plain forward mode (``jacfwd`` inside the solver) would push every basis tangent through
    every scatter blur. Here the rule builds J by groups (``a.groups``): the few variables that
    feed a blur, and the rest, whose tangents then skip the blurs (symbolic zeros); the tangent
    returned is ``J @ t``, so batching over tangents costs a matmul.
    The arrays of ``a`` are explicit arguments (a closure over tracers would leak); their
    tangents are taken as zero (nothing differentiates with respect to the data).
    """
    dyn, static = eqx.partition(a, eqx.is_array)
    return _data_cj(_Hold(static), z, dyn)


def _data_cj_impl(hold, z, dyn):
    a = eqx.combine(dyn, hold.v)
    return _data(_split(z, a), a)


_data_cj = jax.custom_jvp(_data_cj_impl, nondiff_argnums=(0,))


class _Same:
    """The static half of _Args as a jit static argument that compares by content (structure
    and leaves), so two traces of one fit's residual (the solver's ``init`` and its ``step``) see
    equal keys and the second reuses the first's trace of :func:`_data_and_jacobian`."""

    def __init__(self, v):
        self.v = v
        leaves, treedef = jax.tree_util.tree_flatten(v)
        self._key = (treedef, tuple(leaves))
        self._hash = hash(self._key)

    def __hash__(self):
        return self._hash

    def __eq__(self, other):
        return isinstance(other, _Same) and self._hash == other._hash and self._key == other._key


@partial(jax.jit, static_argnums=0)
def _data_and_jacobian(same, z, dyn):
    """(r (m,), J (m, N)): the data residual and its Jacobian, built by groups (a jit of its own:
    its trace is cached, see _Same).

    One ``jax.linearize`` of the residual over the groups, then per group the linear map
    ``vmap``-ed over that group's basis tangents, the other groups' tangents zero. Zero tangents
    enter unbatched, so what depends only on them (the blurs, for every group but the first) is
    evaluated once, not per tangent. Against a ``jacfwd`` per group, the shade graph's primal is
    in the program once instead of once per group: on potato-sphere's Jacobian program ~0.6 s
    less XLA compile and ~10-50 ms less per call, interleaved runs (issue 14); J equal to float
    rounding."""
    TRACES["residual"] += 1
    a = eqx.combine(dyn, same.v)
    zs = _split(z, a)
    if not any(a.groups):   # no unknowns
        r = _data(zs, a)
        return r, jnp.zeros((r.shape[0], 0), r.dtype)
    r, lin = jax.linearize(lambda *q: _data(q, a), *zs)
    cols = jnp.zeros((r.shape[0], z.shape[0]), r.dtype)
    for g, idx in enumerate(a.groups):
        if idx:
            def along(t, g=g):
                return lin(*[t if i == g else jnp.zeros_like(q) for i, q in enumerate(zs)])
            jg = jax.vmap(along, out_axes=1)(jnp.eye(len(idx), dtype=r.dtype))
            cols = cols.at[:, np.array(idx, np.int32)].set(jg)
    return r, cols


def _data_and_jacobian_of(static, z, dyn):
    """:func:`_data_and_jacobian`, from the exported-program cache when it is on
    (``compile_cache.stored_call``): its trace through the shade graph is most of a warm fit's
    per-process cost (issue 14), and the stored program is the same trace."""
    from ..compile_cache import stored_call

    return tuple(stored_call("fit-residual-jacobian", lambda z, dyn: _data_and_jacobian(_Same(static), z, dyn),
                             static, (z, dyn)))


@_data_cj.defjvp
def _data_cj_jvp(hold, primals, tangents):
    z, dyn = primals
    r, cols = _data_and_jacobian_of(hold.v, z, dyn)
    return r, cols @ tangents[0]


def _residual(z, a: _Args):
    """(m + N,) residual: the data residual and the weak prior; aux {'loss': 0.5 sum r^2}."""
    r = jnp.concatenate([_data_residual(z, a), PRIOR * (z - a.z_ref)])
    return r, {"loss": 0.5 * jnp.sum(r * r)}


def _residual_struct(z, a: _Args):
    """``jax.eval_shape(_residual, z, a)`` without tracing the shade graph: the (m + N,) float32
    residual (m = 3 x each fit photo's residual pixels) and its aux. The solver's ``init`` needs
    only these; tracing the residual for them cost ~0.8 s of every fit (issue 14)."""
    m = sum(3 * int(ph.idx.shape[0]) for ph in a.photos)
    return jax.ShapeDtypeStruct((m + int(z.shape[0]),), jnp.float32), {"loss": jax.ShapeDtypeStruct((), jnp.float32)}


def _images(z, a: _Args, statics: tuple, exp_index: tuple[int, ...]):
    """(h, w, 3) float32 numpy renders of ``statics`` at z (exposure fitted where exp_index >= 0).

    Each photo is rendered by ``shading.shade_jit``, the very program ``lookdev render`` /
    ``report`` run: given the same statics, a report after a fit loads it from the persistent
    compile cache instead of compiling it again. The parameters come from a small program.
    """
    from .. import shading

    TRACES["images"] += 1
    params, gains = _image_inputs(z, a, tuple(exp_index))
    out = []
    for st, g in zip(statics, np.asarray(gains)):
        img = np.asarray(shading.shade_jit(params, st), np.float32)
        out.append(np.asarray(composite(img, None if st.behind is None else np.asarray(st.behind)) * g, np.float32))
    return tuple(out)


def _image_inputs(z, a: _Args, exp_index: tuple):
    """(stacked shading parameters, (P,) exposure gains) at z for photos with ``exp_index``."""
    fitted, gains = _fitted_inputs(z, a, exp_index)
    return {**a.base, **fitted}, gains


@eqx.filter_jit
def _fitted_inputs(z, a: _Args, exp_index: tuple):
    """The parameters that z sets (the others are ``a.base``'s) and the exposure gains: a program
    that returned every parameter copied the unfitted ones out (one kernel each; its compile 2.0 -> 1.2 s)."""
    zs = _split(z, a)
    params = _params(zs, a)   # the keys it leaves alone are a.base's own arrays
    return ({k: v for k, v in params.items() if v is not a.base[k]},
            jnp.stack([jnp.asarray(_exposure(zs, a, e), jnp.float32) for e in exp_index]))


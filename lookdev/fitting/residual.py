"""The fit's residual (pure JAX): robust differences of sRGB-encoded renders and photos.

Over all ``fit`` photos jointly, at every pixel inside the photo's mask AND fully covered by
the render. The render compared is the premultiplied ``shade`` composited over the photo's
background (``shading.background``: the dome's radiance), as the camera saw it; at fully
covered pixels that adds exactly 0, and the before / after images (``_images``) are the same
composite, so the fit's ΔE over the whole mask compares like with like at edge pixels. Each channel difference ``d`` goes through a sqrt-Cauchy transform so the squared
residual is the Cauchy loss ``c^2 log(1 + (d/c)^2)``, c = 0.04; each photo is weighted by
``1 / sqrt(3 K)`` (K its pixels). A custom JVP materialises the Jacobian in two groups (the
variables that feed a blur, and the rest), and a weak prior ``3e-3 (z - z_start)`` pins the
directions the photos cannot see.
"""
from __future__ import annotations

from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..io.images import srgb_encode
from ..shading.background import composite
from .unknowns import PRODUCT_KEYS, Z_EXP, from_z, split_product


CAUCHY = 0.04       # robust scale, sRGB units (~10 8-bit levels)


BLUR_KEYS = ("scatter.distance", "scatter.pre_tint", "diffuse.softening_distance", "scatter2.distance",
             "scatter2.pre_tint", "scatter3.distance", "scatter3.pre_tint", *PRODUCT_KEYS)


PRIOR = 3e-3   # weak pull toward the start in z: pins directions the photos do not see


SCALE = 30.0   # residual scale: keeps J^T J >> the solver's initial damping (1), else LM stops early


# Incremented only while jax traces (= compiles). Process-wide on purpose: the compiled
# programs are shared by every fit in the process, and this counts how often they are built.
TRACES = {"solve": 0, "jacobian": 0, "images": 0}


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
    # PRODUCT_KEYS unknowns: (z position, flat position in the (S, 3) tints, lobe section) each,
    # and their (n, 2) split_product coefficients (k_pre, k_post); empty when no product is fitted
    split: tuple = eqx.field(static=True, default=())
    split_k: Any = None


def _params(za, zb, a: _Args) -> dict:
    """Stacked shading parameters (key -> (S,) | (S,3)) from the two variable groups."""
    out = dict(a.base)
    for key, zpos, flat in a.keys:
        g = a.loc[zpos[0]][0]
        src = za if g == 0 else zb
        zz = src[np.array([a.loc[p][1] for p in zpos])]
        sel = np.array(zpos)
        lo, hi = a.lo[sel], a.hi[sel]
        vals = from_z(zz, lo, hi, a.is_log[sel], jnp)
        out[key] = out[key].reshape(-1).at[np.array(flat)].set(vals).reshape(out[key].shape)
    # SEC.color -> SEC.pre_tint, SEC.post_tint per lobe (unknowns.split_product; group 0, it feeds the blur)
    for sec in dict.fromkeys(x[2] for x in a.split):
        rows = np.array([i for i, x in enumerate(a.split) if x[2] == sec])
        zpos = np.array([a.split[i][0] for i in rows])
        flat = np.array([a.split[i][1] for i in rows])
        c = from_z(za[np.array([a.loc[p][1] for p in zpos])], a.lo[zpos], a.hi[zpos], a.is_log[zpos], jnp)
        pre, post = split_product(c, a.split_k[rows, 0], a.split_k[rows, 1], jnp)
        for key, vals in ((f"{sec}.pre_tint", pre), (f"{sec}.post_tint", post)):
            out[key] = out[key].reshape(-1).at[flat].set(vals).reshape(out[key].shape)
    return out


def _exposure(zb, a: _Args, exp_index: int):
    if exp_index < 0:
        return 1.0
    return jnp.exp2(Z_EXP * jnp.tanh(zb[a.loc[exp_index][1]] / Z_EXP))


def _data(za, zb, a: _Args):
    """(m,) data residual over the fit photos (robust, sRGB, weighted)."""
    from .. import shading

    params = _params(za, zb, a)
    rs = []
    for ph in a.photos:
        # like the photo: the render over what the camera sees behind it (edge pixels mix both)
        img = composite(shading.shade(params, ph.static), ph.static.behind).reshape(-1, 3)
        pred = img[ph.idx] * _exposure(zb, a, ph.exp_index)
        d = srgb_encode(pred, clip=False) - ph.target
        rs.append((robust(d) * ph.weight).reshape(-1))
    return jnp.concatenate(rs)


class _Hold:
    """Identity-hashed holder of non-array leaves (the static half of _Args for custom_jvp, a
    solver state's functions for the step loop): jit sees one object, not their contents."""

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
    from .. import shading

    TRACES["images"] += 1
    ia, ib = np.array(a.group_a, np.int32), np.array(a.group_b, np.int32)
    za, zb = z[ia], z[ib]
    params = _params(za, zb, a)
    return tuple(composite(shading.shade(params, st), st.behind) * _exposure(zb, a, e)
                 for st, e in zip(statics, exp_index))


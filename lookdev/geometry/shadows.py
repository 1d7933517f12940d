"""Shadow maps (lighting chapter section 2, soft shadows of area lights): depth maps rendered
from a light's point of view (numpy z-buffer by default, lookdev.geometry.raster.rasterize with
BACKEND = "raster"; both give the same maps).

Static (geometry and lights never change during a fit): maps are built in numpy, and the
PCF lookup is one jitted kernel over bucketed point counts.

Conventions are camera.py's: view space looks down -Z, +Y up; OpenGL clip space; row 0 of a
map is NDC y = +1; texel (i, j) centre sits at pixel coordinate (j + 0.5, i + 0.5).
Maps store LINEAR view depth d = -z_view (float32, +inf where no geometry).

Anti-acne: receiver-plane depth. For every texel a lookup touches, the receiver's depth is
taken where that texel's ray meets the receiver's tangent plane (exact for planar receivers,
conservative for convex ones), plus a small constant bias. Filtering is PCF: pcf x pcf
bilinear taps one texel apart, which softens edges the way the seed's deep shadows are soft.

Public API
    ShadowMap (one frustum) ; PointShadow (1 frustum or 6 cube faces around a point)
    depth_map(vertices, faces, view, proj, res) -> (res, res) f32 linear depth
    point_shadow(eye, vertices, faces, bounds, res) -> PointShadow
    directional_shadow(direction, vertices, faces, bounds, res) -> ShadowMap
    ShadowMap.visibility(points, normals, pcf) / PointShadow.visibility(...) -> (N,) f32 in [0, 1]
"""
from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from .camera import look_at_view
from .raster import to_device

# Receiver-plane extrapolation is clamped to this depth slope (texels of depth per texel):
# at grazing angles the tangent plane runs off to infinity; cos(theta) is ~0 there anyway.
_MAX_SLOPE = 64.0
# Constant bias in texels (covers curvature of convex/concave receivers and float32 depth).
_CONST_BIAS_TEXELS = 0.75


def _persp(l, r, b, t, n, f):
    """Asymmetric perspective clip matrix; l..t are tangents (x/d, y/d) of the frustum sides."""
    return np.array([
        [2 / (r - l), 0, (r + l) / (r - l), 0],    # x_clip = (2x + (r+l) z)/(r-l); w = -z
        [0, 2 / (t - b), (t + b) / (t - b), 0],
        [0, 0, (f + n) / (n - f), 2 * f * n / (n - f)],
        [0, 0, -1, 0]], np.float64)


def _ortho(l, r, b, t, n, f):
    return np.array([
        [2 / (r - l), 0, 0, -(r + l) / (r - l)],
        [0, 2 / (t - b), 0, -(t + b) / (t - b)],
        [0, 0, -2 / (f - n), -(f + n) / (f - n)],
        [0, 0, 0, 1]], np.float64)


# Backend for shadow depth maps: "numpy" (default; a small exact z-buffer below, no JIT
# compiles, which matters because every light view has different triangle-size statistics)
# or "raster" (lookdev.raster.rasterize; tests check that both agree).
BACKEND = "numpy"


def depth_map(vertices: np.ndarray, faces: np.ndarray, view: np.ndarray, proj: np.ndarray,
              res: int, backend: str | None = None) -> np.ndarray:
    """Linear view depth (res, res) f32 (+inf where empty) of the triangles seen through
    (view, proj); proj is one of this module's perspective / orthographic matrices."""
    v = np.asarray(vertices, np.float64)
    q = v @ view[:3, :3].T + view[:3, 3]
    if (backend or BACKEND) == "raster":
        return _depth_raster(q, faces, proj, res)
    return _depth_numpy(q, np.asarray(faces, np.int64), proj, res)


def _depth_raster(q, faces, proj, res):
    import jax.numpy as jnp

    from lookdev.geometry import raster

    clip = np.concatenate([q, np.ones((len(q), 1))], 1) @ proj.T
    rast = raster.rasterize(jnp.asarray(clip, jnp.float32), jnp.asarray(faces, jnp.int32), (res, res))
    tri = np.asarray(rast.tri_id)
    bary = np.asarray(rast.bary, np.float64)
    d_v = -q[:, 2]
    hit = tri >= 0
    f = np.asarray(faces)[np.where(hit, tri, 0)]
    b1, b2 = bary[..., 0], bary[..., 1]
    # perspective-correct barycentrics are world-space barycentrics, so view depth is exact
    d = (1 - b1 - b2) * d_v[f[..., 0]] + b1 * d_v[f[..., 1]] + b2 * d_v[f[..., 2]]
    return np.where(hit, d, np.inf).astype(np.float32)


def _clip_near(q, faces, near):
    """Clip view-space triangles against depth >= near (-z >= near). Returns (P (T,3,3) view-space
    triangle corners)."""
    tri = q[faces]                                                   # (F,3,3)
    d = -tri[..., 2]
    behind = d < near
    nb = behind.sum(1)
    keep = tri[nb == 0]
    extra = []
    for t, bmask in zip(tri[(nb > 0) & (nb < 3)], behind[(nb > 0) & (nb < 3)]):
        poly = []
        for i in range(3):                                           # Sutherland-Hodgman
            a, b = t[i], t[(i + 1) % 3]
            da, db = -a[2] - near, -b[2] - near
            if da >= 0:
                poly.append(a)
            if (da >= 0) != (db >= 0):
                poly.append(a + (b - a) * (da / (da - db)))
        for i in range(1, len(poly) - 1):
            extra.append([poly[0], poly[i], poly[i + 1]])
    if extra:
        keep = np.concatenate([keep, np.asarray(extra)])
    return keep


def _depth_numpy(q, faces, proj, res):
    """Exact z-buffer at texel centres (inclusive edges: no cracks; double cover is harmless
    for a min-depth map). Triangles are binned by bounding-box size so the work is
    O(covered texels), not O(F * res^2)."""
    H = W = int(res)
    persp = proj[3, 2] != 0
    clip = False
    if persp:
        # near distance from the matrix: z_ndc = -1 at d = near
        A, B = proj[2, 2], proj[2, 3]
        near = B / (A - 1.0)
        clip = bool(np.any(-q[faces.reshape(-1), 2] < near * (1 - 1e-9)))
    if len(faces) == 0:
        return np.full((H, W), np.inf, np.float32)
    if clip:   # triangles cross the near plane: clip them, then project the new corners
        T = _clip_near(q, faces, near * (1 - 1e-9))
        if len(T) == 0:
            return np.full((H, W), np.inf, np.float32)
        P, idx3 = T.reshape(-1, 3), None
    else:
        # nothing to clip: project each vertex once and gather the corners (the same numbers
        # as projecting every corner, with a sixth of the work on a closed mesh)
        P, idx3 = q, faces
    X = np.concatenate([P, np.ones((len(P), 1))], 1) @ proj.T
    w = X[:, 3]
    sx = (X[:, 0] / w + 1) * 0.5 * W
    sy = (1 - X[:, 1] / w) * 0.5 * H
    dv = -P[:, 2]                                                    # view depth
    u = 1.0 / dv if persp else dv                                    # affine in screen space
    if idx3 is None:
        sx, sy, u = sx.reshape(-1, 3), sy.reshape(-1, 3), u.reshape(-1, 3)
    else:
        sx, sy, u = sx[idx3], sy[idx3], u[idx3]                      # (T,3)
    # signed area; drop degenerate
    area = (sx[:, 1] - sx[:, 0]) * (sy[:, 2] - sy[:, 0]) - (sx[:, 2] - sx[:, 0]) * (sy[:, 1] - sy[:, 0])
    x0 = np.ceil(sx.min(1) - 0.5).astype(np.int64)
    x1 = np.floor(sx.max(1) - 0.5).astype(np.int64)
    y0 = np.ceil(sy.min(1) - 0.5).astype(np.int64)
    y1 = np.floor(sy.max(1) - 0.5).astype(np.int64)
    x0, y0 = np.maximum(x0, 0), np.maximum(y0, 0)
    x1, y1 = np.minimum(x1, W - 1), np.minimum(y1, H - 1)
    ok = (np.abs(area) > 1e-12) & (x1 >= x0) & (y1 >= y0)
    zbuf = np.full(H * W, np.inf)
    idx = np.nonzero(ok)[0]
    size = np.maximum(x1 - x0 + 1, y1 - y0 + 1)[idx]
    # items: (triangle, window origin) with a k x k window; big boxes are tiled by 32 x 32
    classes = (1, 2, 4, 8, 16, 32)
    items = {k: [] for k in classes}
    lo = 0
    for k in classes:
        sel = idx[(size > lo) & (size <= k)]
        items[k].append((sel, x0[sel], y0[sel]))
        lo = k
    big = idx[size > 32]
    for t in big:                                                    # few, large triangles
        gx, gy = np.meshgrid(np.arange(x0[t], x1[t] + 1, 32), np.arange(y0[t], y1[t] + 1, 32))
        items[32].append((np.full(gx.size, t), gx.ravel(), gy.ravel()))
    inv_area = 1.0 / np.where(ok, area, 1.0)
    for k, lst in items.items():
        tri = np.concatenate([a for a, _, _ in lst])
        if len(tri) == 0:
            continue
        ox = np.concatenate([b for _, b, _ in lst])
        oy = np.concatenate([c for _, _, c in lst])
        dx, dy = np.meshgrid(np.arange(k), np.arange(k))
        dx, dy = dx.ravel(), dy.ravel()
        step = max(1, (1 << 21) // (k * k))                         # bounded temporaries
        for a in range(0, len(tri), step):
            t = tri[a:a + step]
            px = ox[a:a + step, None] + dx[None]
            py = oy[a:a + step, None] + dy[None]
            cx, cy = px + 0.5, py + 0.5
            xs, ys = sx[t], sy[t]
            # barycentrics from edge functions (areas of sub-triangles)
            l1 = ((cx - xs[:, 0, None]) * (ys[:, 2, None] - ys[:, 0, None])
                  - (xs[:, 2, None] - xs[:, 0, None]) * (cy - ys[:, 0, None])) * inv_area[t, None]
            l2 = ((xs[:, 1, None] - xs[:, 0, None]) * (cy - ys[:, 0, None])
                  - (cx - xs[:, 0, None]) * (ys[:, 1, None] - ys[:, 0, None])) * inv_area[t, None]
            l0 = 1.0 - l1 - l2
            eps = -1e-9
            inside = ((l0 >= eps) & (l1 >= eps) & (l2 >= eps) & (px <= x1[t, None]) & (py <= y1[t, None]))
            uu = l0 * u[t, 0, None] + l1 * u[t, 1, None] + l2 * u[t, 2, None]
            d = 1.0 / np.maximum(uu, 1e-300) if persp else uu
            pix = (py * W + px)[inside]
            np.minimum.at(zbuf, pix, d[inside])
    return zbuf.reshape(H, W).astype(np.float32)


@dataclass
class ShadowMap:
    """One shadow frustum. view (4,4) world->view; kind 'persp' (l..t are tangents) or
    'ortho' (l..t in world units); depth (res,res) f32 linear view depth."""
    kind: str
    view: np.ndarray
    l: float
    r: float
    b: float
    t: float
    near: float
    far: float
    depth: np.ndarray

    @property
    def res(self) -> int:
        return self.depth.shape[0]

    def proj(self) -> np.ndarray:
        f = _persp if self.kind == "persp" else _ortho
        return f(self.l, self.r, self.b, self.t, self.near, self.far)

    def visibility(self, points: np.ndarray, normals: np.ndarray, pcf: int = 3,
                   valid: np.ndarray | None = None) -> np.ndarray:
        """Fraction (N,) f32 of PCF taps that see the light. Points outside the frustum are lit
        (maps cover the whole scene, so nothing can occlude them). normals (N,3): the receiver
        plane's normals (geometric normals of the triangles under the points)."""
        out = visibility_one(self, points, normals, pcf)
        if valid is not None:
            out = np.where(valid, out, 1.0).astype(np.float32)
        return out


# (map, point) pairs per kernel call. Every call of a map stack is one chunk, the last one padded
# (why: one compiled kernel per map stack instead of one per remainder size; a potato-sphere fit
# compiled 7 PCF kernels, ~0.6 s each cold). 16,384-pair calls run as fast per pair as 65,536 ones
# (22 against 25-30 ms for 65,536 pairs, 64 maps of 96^2 or 16 of 256^2).
_VIS_CHUNK = 16384
_VIS_SMALL = 4096   # a map stack with fewer pairs pads them to a power of two (at least _VIS_MIN)
_VIS_MIN = 1024
# stacks of fewer maps pad to this many: the kernel's cost is in its points, not its maps (16 or 8
# maps of 256^2: 10 ms a call either way), and potato-sphere's holdouts stacked 8 where its fit
# photos stacked 16, one more compile (~0.9 s of CPU with an empty compile cache; issue 14)
_VIS_MIN_MAPS = 16
_VIS_PAD_TEXELS = 1 << 20   # ... as long as the stack holds at most this many texels (4 MB): 16 of 256^2, 1 of 1024^2


def _leaves(m, p: np.ndarray, idx: np.ndarray) -> list:
    """[(ShadowMap, positions into idx), ...]: which single frustum of ``m`` (a ShadowMap,
    PointShadow or Focused) serves each point p[idx] (p (N,3) f64)."""
    if isinstance(m, ShadowMap):
        return [(m, np.arange(len(idx)))]
    if isinstance(m, PointShadow):
        if not m.cube:
            return _leaves(m.maps[0], p, idx)
        face = np.argmax((p[idx] - m.eye) @ np.stack([f for f, _ in _CUBE]).T, axis=1)
        return [(leaf, sel[pos]) for k, fm in enumerate(m.maps)
                for sel in [np.nonzero(face == k)[0]] if len(sel)
                for leaf, pos in _leaves(fm, p, idx[sel])]
    if isinstance(m, Focused):
        q = p[idx]
        inside = np.all((q >= m.box[0]) & (q <= m.box[1]), axis=1)
        return [(leaf, sel[pos]) for part, sel in ((m.near, np.nonzero(inside)[0]), (m.wide, np.nonzero(~inside)[0]))
                if len(sel) for leaf, pos in _leaves(part, p, idx[sel])]
    raise TypeError(f"not a shadow map: {type(m).__name__}")


def visibility_batch(tests, points: np.ndarray, normals: np.ndarray, pcf: int = 3) -> list:
    """PCF visibility of many (map, point set) tests in a few kernel calls.

    tests: [(m, idx), ...], m a ShadowMap / PointShadow / Focused, idx (k,) int indices into
    points (N,3) with receiver normals (N,3). Returns [(k,) f32, ...], one per test: the share
    of pcf x pcf taps of points[idx] that see the light through m. Every (frustum, point) pair of
    one map shape (kind, resolution) goes through one jitted kernel over stacked maps, so an
    area light or a dome costs a few calls instead of one per sample map (why: 518 small calls
    were half of a fit's static data)."""
    p64 = np.asarray(points, np.float64).reshape(-1, 3)
    p32 = p64.astype(np.float32)
    n32 = np.asarray(normals, np.float32).reshape(-1, 3)
    outs = [np.ones(len(idx), np.float32) for _, idx in tests]
    groups: dict = {}
    for t, (m, idx) in enumerate(tests):
        idx = np.asarray(idx, np.int64).reshape(-1)
        if len(idx):
            for leaf, pos in _leaves(m, p64, idx):
                groups.setdefault((leaf.kind, leaf.res), []).append((leaf, t, pos, idx[pos]))
    pcf = max(int(pcf), 1)
    for (kind, res), items in groups.items():
        slot: dict = {}   # each frustum stacked once, however many tests use it
        for it in items:
            slot.setdefault(id(it[0]), (len(slot), it[0]))
        maps = [m for _, m in slot.values()]
        # power-of-two map counts, and at least _VIS_MIN_MAPS while their padding stays small: few compiles
        least = 1 << max(0, min(_VIS_MIN_MAPS, _VIS_PAD_TEXELS // (res * res)).bit_length() - 1)
        n_maps = max(least, 1 << (len(maps) - 1).bit_length())
        pad = n_maps - len(maps)
        depths = np.stack([m.depth for m in maps] + [np.zeros((res, res), np.float32)] * pad)
        views = np.stack([m.view for m in maps] + [np.eye(4)] * pad)
        frusta = np.array([[m.l, m.r, m.b, m.t, m.far] for m in maps] + [[-1, 1, -1, 1, 1]] * pad)
        args = (to_device(depths, np.float32), to_device(views, np.float32), to_device(frusta, np.float32))
        li = np.concatenate([np.full(len(it[3]), slot[id(it[0])][0], np.int32) for it in items])
        pi = np.concatenate([it[3] for it in items])
        vals = np.empty(len(pi), np.float32)
        small = len(pi) < _VIS_SMALL
        for a in range(0, len(pi), _VIS_CHUNK):
            k = min(_VIS_CHUNK, len(pi) - a)
            size = max(_VIS_MIN, 1 << (k - 1).bit_length()) if small else _VIS_CHUNK
            sl = np.pad(li[a:a + k], (0, size - k))
            sp = np.pad(pi[a:a + k], (0, size - k))
            vals[a:a + k] = np.asarray(_pcf_stored((*args, sl, p32[sp], n32[sp]), kind == "persp", pcf))[:k]
        off = 0
        for leaf, t, pos, _ in items:
            outs[t][pos] = vals[off:off + len(pos)]
            off += len(pos)
    return outs


def visibility_one(m, points: np.ndarray, normals: np.ndarray, pcf: int = 3) -> np.ndarray:
    """(N,) f32 PCF visibility of every point through the map ``m`` (see visibility_batch)."""
    n = len(np.asarray(points).reshape(-1, 3))
    return visibility_batch([(m, np.arange(n))], points, normals, pcf)[0]


def _pcf_stored(args: tuple, persp: bool, pcf: int):
    """:func:`_pcf_visibility` of ``args`` from the exported-program cache when it is on
    (compile_cache.stored_call): a warm process skips its trace and lowering (~0.3 s per shape; a
    fit's statics look up two or three shapes, and every render and report its own; issue 14)."""
    from ..compile_cache import stored_call

    return stored_call("pcf-visibility", lambda *a: _pcf_visibility(*a, persp=persp, pcf=pcf), (persp, pcf), args)


@functools.partial(jax.jit, static_argnames=("persp", "pcf"))
def _pcf_visibility(depths, views, lrbtf, li, p, n, persp: bool, pcf: int):
    """PCF shadow test of points p (N,3) with receiver normals n (N,3), each against the map li (N,).

    depths (L,R,R) f32 linear view depth; views (L,4,4) world->view; lrbtf (L,5): frustum l, r,
    b, t (tangents for perspective maps, world units for orthographic ones) and far. Returns
    (N,) f32: the share of pcf x pcf bilinear taps, one texel apart, that see the light.
    """
    R = depths.shape[1]
    V = views[li]
    fr = lrbtf[li]
    l, r, b, t, far = (fr[:, i] for i in range(5))
    # p @ V[:3, :3].T + V[:3, 3], the sum written out (one order for every map)
    q = p[:, 0:1] * V[:, :3, 0] + p[:, 1:2] * V[:, :3, 1] + p[:, 2:3] * V[:, :3, 2] + V[:, :3, 3]
    nv = n[:, 0:1] * V[:, :3, 0] + n[:, 1:2] * V[:, :3, 1] + n[:, 2:3] * V[:, :3, 2]
    d = -q[:, 2]
    if persp:
        front = d > 1e-12 * jnp.maximum(far, 1.0)
        ds = jnp.where(front, d, 1.0)
        sx, sy = q[:, 0] / ds, q[:, 1] / ds
    else:
        front = jnp.ones(d.shape, bool)
        sx, sy = q[:, 0], q[:, 1]
    # continuous texel coordinates, integer = texel centre
    cx = (sx - l) / (r - l) * R - 0.5
    cy = (t - sy) / (t - b) * R - 0.5
    # world size of one texel at the point (for biases)
    tx = (r - l) / R
    texel = jnp.abs(tx * d) if persp else jnp.abs(tx)
    bias = _CONST_BIAS_TEXELS * texel + 1e-6 * jnp.maximum(jnp.abs(far), 1.0)
    offs = np.arange(pcf) - (pcf - 1) / 2.0
    ox, oy = (jnp.asarray(o.reshape(-1), jnp.float32) for o in np.meshgrid(offs, offs))   # (T,)
    ux, uy = cx[:, None] + ox[None], cy[:, None] + oy[None]                               # (N,T)
    x0, y0 = jnp.floor(ux), jnp.floor(uy)
    fx, fy = ux - x0, uy - y0
    lc, rc, bc, tc = l[:, None], r[:, None], b[:, None], t[:, None]
    lit = jnp.zeros(ux.shape)
    tot = jnp.zeros(ux.shape)   # bilinear weights sum to 1 only up to float32 rounding
    for dx, dy in ((0, 0), (1, 0), (0, 1), (1, 1)):
        xi, yi = x0 + dx, y0 + dy
        w = (fx if dx else 1 - fx) * (fy if dy else 1 - fy)
        inside = (xi >= 0) & (xi < R) & (yi >= 0) & (yi < R)
        stored = depths[li[:, None], jnp.clip(yi, 0, R - 1).astype(jnp.int32), jnp.clip(xi, 0, R - 1).astype(jnp.int32)]
        # receiver depth where this texel's ray meets the tangent plane
        sx_t = lc + (xi + 0.5) / R * (rc - lc)
        sy_t = tc - (yi + 0.5) / R * (tc - bc)
        if persp:
            # ray X = s * (sx_t, sy_t, -1); plane nv.(X - q) = 0
            num = jnp.sum(nv * q, axis=1)[:, None]
            den = nv[:, 0, None] * sx_t + nv[:, 1, None] * sy_t - nv[:, 2, None]
        else:
            # ray X = (sx_t, sy_t, -s)
            num = (nv[:, 0, None] * (sx_t - q[:, 0, None]) + nv[:, 1, None] * (sy_t - q[:, 1, None])
                   - nv[:, 2, None] * q[:, 2, None])
            den = jnp.broadcast_to(nv[:, 2, None], sx_t.shape)
        ok = jnp.abs(den) > 1e-12
        s_ = jnp.where(ok, num / jnp.where(ok, den, 1.0), d[:, None])
        dist_tex = jnp.hypot(xi - cx[:, None], yi - cy[:, None]) + 0.5
        lim = _MAX_SLOPE * dist_tex * texel[:, None]
        recv = d[:, None] + jnp.clip(s_ - d[:, None], -lim, lim)
        vis = (stored >= recv - bias[:, None]) | ~inside
        lit = lit + w * vis
        tot = tot + w
    # divided by the weights' own sum, so a point no tap finds occluded reads exactly 1
    return jnp.where(front, jnp.sum(lit, axis=1) / jnp.sum(tot, axis=1), 1.0)


def _corners(bounds: np.ndarray) -> np.ndarray:
    lo, hi = np.asarray(bounds, np.float64)
    return np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])


def _padded(bounds: np.ndarray, pad: float = 0.02) -> np.ndarray:
    lo, hi = np.asarray(bounds, np.float64)
    ext = max(float(np.linalg.norm(hi - lo)), 1e-6)
    return np.stack([lo - pad * ext, hi + pad * ext])


def directional_shadow(direction, vertices, faces, bounds, res: int, focus=None) -> ShadowMap:
    """Orthographic map looking along `direction` (light -> scene), fitted to the bounds' box.

    focus: optional (2,3) box; the map's footprint covers only it (sharper texels on the food
    when the scene has a big board) while its depth range still spans ``bounds``, so every
    occluder between the light and the box is in the map."""
    dvec = np.asarray(direction, np.float64)
    dvec = dvec / np.linalg.norm(dvec)
    b = _padded(bounds)
    fb = b if focus is None else _padded(focus)
    c = 0.5 * (fb[0] + fb[1])
    rad = 0.5 * float(np.linalg.norm(b[1] - b[0]))
    eye = c - dvec * (2.0 if focus is None else 4.0) * rad   # beyond every corner of ``bounds``
    V = look_at_view(eye, c)
    q = _corners(fb) @ V[:3, :3].T + V[:3, 3]
    l, r = q[:, 0].min(), q[:, 0].max()
    bo, t = q[:, 1].min(), q[:, 1].max()
    # square texels: equalise extents
    half = 0.5 * max(r - l, t - bo)
    mx, my = 0.5 * (l + r), 0.5 * (bo + t)
    qd = _corners(b) @ V[:3, :3].T + V[:3, 3]
    near, far = float((-qd[:, 2]).min()) * 0.99, float((-qd[:, 2]).max()) * 1.01
    sm = ShadowMap("ortho", V, mx - half, mx + half, my - half, my + half, near, far,
                   np.empty((res, res), np.float32))
    sm.depth = depth_map(vertices, faces, V, sm.proj(), res)
    return sm


_CUBE = [(np.array(f), np.array(u)) for f, u in (
    ((1, 0, 0), (0, 1, 0)), ((-1, 0, 0), (0, 1, 0)), ((0, 1, 0), (0, 0, 1)),
    ((0, -1, 0), (0, 0, 1)), ((0, 0, 1), (0, 1, 0)), ((0, 0, -1), (0, 1, 0)))]


@dataclass
class PointShadow:
    """Shadow maps around a point: one frustum aimed at the scene when the scene fits a
    moderate cone, else the 6 faces of a cube map (faces[k] looks along _CUBE[k])."""
    eye: np.ndarray
    maps: list
    cube: bool

    def visibility(self, points: np.ndarray, normals: np.ndarray, pcf: int = 3) -> np.ndarray:
        """(N,) f32 visibility; each point through the cube face it lies in (argmax of its direction)."""
        return visibility_one(self, points, normals, pcf)


def point_shadow(eye, vertices, faces, bounds, res: int, pcf: int = 3, focus=None) -> PointShadow | None:
    """Shadow map(s) as seen from the point `eye` covering the bounds' box (focus: optional
    (2,3) box the frustum is fitted to instead; occluders nearer the eye stay in range; None
    when one frustum cannot cover the focus box: the scene's cube map serves it as well)."""
    eye = np.asarray(eye, np.float64)
    b = _padded(bounds if focus is None else focus)
    c = 0.5 * (b[0] + b[1])
    ext = float(np.linalg.norm(b[1] - b[0]))
    if np.linalg.norm(c - eye) > 1e-9 * ext:
        V = look_at_view(eye, c)
        q = _corners(b) @ V[:3, :3].T + V[:3, 3]
        d = -q[:, 2]
        if d.min() > 0.02 * ext:
            sx, sy = q[:, 0] / d, q[:, 1] / d
            l, r, bo, t = sx.min(), sx.max(), sy.min(), sy.max()
            if max(r - l, t - bo) < 3.0:       # < ~56 deg half-angle: one map is efficient
                half = 0.5 * max(r - l, t - bo)
                mx, my = 0.5 * (l + r), 0.5 * (bo + t)
                near, far = float(d.min()) * 0.99, float(d.max()) * 1.01
                if focus is not None:   # occluders between the eye and the focus box
                    near = max(near * 0.05, 1e-4 * ext)
                sm = ShadowMap("persp", V, mx - half, mx + half, my - half, my + half, near, far,
                               np.empty((res, res), np.float32))
                sm.depth = depth_map(vertices, faces, V, sm.proj(), res)
                return PointShadow(eye, [sm], False)
    if focus is not None:   # the focus box needs a cube map: the whole scene's is as good
        return None
    # cube map; a margin of pcf texels so filter taps near face edges stay inside the face
    m = 1.0 + 2.0 * (pcf + 1) / res
    dist = np.linalg.norm(_corners(b) - eye, axis=1)
    near = max(1e-4 * ext, 1e-6)
    far = float(dist.max()) * 1.01 * np.sqrt(3.0)
    maps = []
    for f, u in _CUBE:
        V = look_at_view(eye, eye + f, u)
        sm = ShadowMap("persp", V, -m, m, -m, m, near, far, np.empty((res, res), np.float32))
        sm.depth = depth_map(vertices, faces, V, sm.proj(), res)
        maps.append(sm)
    return PointShadow(eye, maps, True)


@dataclass
class Focused:
    """A sharp map fitted to a focus box (the food) with the scene-wide map as a fallback:
    points inside ``box`` (2,3) use ``near``, the rest ``wide``. Same visibility() as a map."""
    wide: Any
    near: Any
    box: np.ndarray

    def __getattr__(self, name):   # everything else (kind, cube, eye, ...) is the wide map's
        if name in ("wide", "near", "box"):
            raise AttributeError(name)
        return getattr(self.wide, name)

    def visibility(self, points: np.ndarray, normals: np.ndarray, pcf: int = 3, valid=None) -> np.ndarray:
        """(N,) f32 visibility: points inside ``box`` through ``near``, the rest through ``wide``."""
        return visibility_one(self, points, normals, pcf)

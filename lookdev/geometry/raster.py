"""Binned triangle rasterizer with nvdiffrast-style primitives (rasterize / interpolate / antialias).

Algorithm (why: XLA on CPU has no rasterizer, and testing every triangle at every pixel is
O(F*H*W), hopeless at 1M triangles, so every triangle only tests the pixels of its own box):

1. Triangle setup, one jit kernel over all faces (`_tri_setup`; sizes padded to buckets):
   - per-vertex pixel coordinates sx = (x/w+1)W/2, sy = (1-y/w)H/2 (row 0 = top), NDC
     depth zn = z/w, float32; every triangle sees bit-identical vertex values.
   - triangles wholly outside one clip plane are dropped; the rare ones crossing the near
     plane (z < -w) or the eye plane are clipped on the host (Sutherland-Hodgman) into
     sub-triangles that keep the original face id.
   - three edge functions per triangle in a canonical form: each edge is evaluated from its
     lexicographically smaller endpoint, so the two triangles sharing an edge compute exactly
     negated values (watertight: no cracks, no double coverage); pixel centres exactly on an
     edge go to the side whose inward normal is lexicographically positive (a top-left rule:
     exactly one of two neighbours takes them).
   - the bounding box of covered pixel centres, and a tile size k in {1, 2, 4, 8} minimising a
     cost model (per-tile gathers vs per-pixel tests), with ceil(nx/k)*ceil(ny/k) tiles.
2. Host: np.repeat expands triangles to work items (tri, tile number) per tile class.
   Data is kept structure-of-arrays because column gathers are ~7x faster than row gathers
   on XLA:CPU; item lists are padded to buckets so similar meshes reuse compiled kernels.
3. Raster kernel (one jit, or windowed passes for huge inputs): per tile, edge tests at the
   k*k pixel centres, depth as the barycentric (convex) combination of vertex NDC depths,
   near/far and depth_floor tests; depth test and tie-break in one int64 scatter-min of one
   k x k window per tile into an (H + 8, W + 8) buffer of keys (order-preserving bits of z)
   << 32 | (2^32 - 1 - face id), the maximum where a pixel is not covered: nearest wins,
   deterministic ties (largest id wins); see _depth_key. A raster plan (`Plan`) runs views of
   several sizes in one program: one buffer as large as the largest, each view cropped from it.
4. Finish: z and id decoded from the keys; perspective-correct barycentrics of the winning
   face at each pixel centre with the 2D-homogeneous formula (valid for vertices behind the
   eye, differentiable in clip; public as `barycentrics`), depth = the z bits of the key (so
   depth peeling compares exactly).

antialias walks silhouette edges in screen space (see its docstring).

Conventions: clip space is OpenGL-style (-w <= x,y,z <= w visible). Pixel (row i, col j) has its
centre at NDC x = (j+0.5)/W*2-1, y = 1-(i+0.5)/H*2: row 0 is the TOP of the image (unlike
nvdiffrast, whose row 0 is y = -1). No culling by default; front faces are counter-clockwise
in NDC (OpenGL convention).
"""
from __future__ import annotations

import sys
from functools import partial
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from lookdev.io.errors import LookdevError

__all__ = [
    "Raster",
    "Plan",
    "rasterize",
    "rasterize_depth",
    "depth_peel",
    "barycentrics",
    "interpolate",
    "antialias",
    "antialias_topology",
    "antialias_segments",
    "AATopology",
    "AASegments",
    "downsample",
]

_WINDOW = 1 << 23  # candidates per kernel launch (bounds temporary memory to a few hundred MB)
_TILES = (1, 2, 4, 8)  # tile sides; each triangle's box is covered by tiles of one size
_TILE_COST = 4.0  # modelled cost of one tile's setup (gathers) in units of one pixel test (measured)
_BBOX_EPS = 1e-3  # px; widen candidate boxes so float rounding never loses a covered centre


class Plan(NamedTuple):
    """One view's entry in a raster plan (``shading.static.raster_plan``), passed as
    :func:`rasterize`'s ``min_items``: at least ``items`` work items per tile class, into a key
    buffer of ``size`` (Hb, Wb) >= the view's (H, W). Views of different sizes planned to one
    (items, size) run one compiled raster program (a fit's 160^2, 320^2 and 128^2 views: one
    program, not three; each compile ~1-2 s with an empty cache). The Raster is the view's own,
    cropped from the buffer: the same ids, barycentrics and depths as unplanned."""
    items: tuple
    size: tuple


class Raster(NamedTuple):
    """Rasterizer output (a pytree).

    tri_id: (H, W) int32, index into `faces` of the visible triangle, -1 where empty.
    bary:   (H, W, 2) float32, perspective-correct barycentric weights of the triangle's
            vertices 1 and 2 (vertex 0 weight = 1 - b1 - b2); 0 where empty.
    depth:  (H, W) float32, NDC z in [-1, 1] of the visible fragment, +inf where empty.
    """

    tri_id: jax.Array
    bary: jax.Array
    depth: jax.Array


# ----------------------------------------------------------------------------- setup


def _bucket(n: int, lo: int = 256) -> int:
    """Round up to a size bucket: 8 steps per octave (<= 12.5% padding), at least `lo`."""
    n = max(int(n), lo)
    step = 1 << max(0, n.bit_length() - 4)
    return -(-n // step) * step


_COARSE_ITEMS = 1 << 16   # a tile class's items up to here pad to a power of two


def _item_bucket(n: int) -> int:
    """Padded size of one tile class's work items in a kernel launch: a power of two (at least
    512) up to _COARSE_ITEMS, then :func:`_bucket`. Why coarse: the photos of a packet differ in
    how many (triangle, tile) items each class gets, and with 8 steps per octave potato-sphere's
    four draft photos compiled six raster kernels, and each kernel compile saved is ~0.9 s with
    an empty compile cache. A dummy item costs about what a real one does (8 steps per octave
    instead, in one process: the 5,120-triangle benchmark 4.6 -> 3.6 ms; but potato-sphere's
    empty-cache fit 1.8-6.2 s and ``make demo`` ~7 s slower, 8 raster programs instead of 5, two
    runs each): :func:`_rebalance` fills the padding instead."""
    n = max(int(n), 512)
    return 1 << (n - 1).bit_length() if n <= _COARSE_ITEMS else _bucket(n, 512)


def _box_tiles(nx, ny, k: int):
    """Tiles of side ``k`` covering boxes of nx x ny pixels (numpy or JAX integer arrays, in
    their dtype): the triangle set-up's cost model and :func:`_rebalance` count alike."""
    return ((nx + k - 1) // k) * ((ny + k - 1) // k)


def _rebalance(cls, nt, boxes, per_class):
    """Move triangles between tile classes so that a class's work items fit a smaller bucket.

    cls (T,) i32 tile class per triangle (-1: none), nt (T,) its tiles, boxes: a function
    giving (nx, ny) (T,) i32, each triangle's box in pixels (fetched only when something may
    move), per_class (2, C) i32 work items and triangles per class -> (cls, nt), new arrays
    where anything moved. Each class pads to :func:`_item_bucket` of its count, and a padding item
    costs about what a real one does (its gathers, k*k pixel tests and scatter: ~4 ns per unit of
    ``_TILE_COST + k*k`` here): a class just over a power of two runs nearly twice its work
    (5,120 triangles at 256^2: the 4x4 class's 8,390 items padded to 16,384). A class that can drop
    to the bucket below by moving some triangles into another class's padding (where they cost
    no more than the padding did) does so, the triangles with the fewest items added per item
    removed first; only where the padding saved outweighs this search (~30 ns a candidate
    triangle). Any tile size covers a triangle's box, so the triangle ids and barycentrics are
    the same; a depth may differ in its last bit (the tile classes' loops round the plane
    equation alike only up to LLVM's vectorisation). The buckets stay :func:`_item_bucket`'s
    (programs are shared as before). Deterministic: stable orders only. Views so large that a
    class runs in windows are left alone."""
    count = np.asarray(per_class[0], np.int64).copy()
    ntri = np.asarray(per_class[1], np.int64)
    C = len(_TILES)
    bucket = [_item_bucket(n) for n in count]
    weight = [_TILE_COST + k * k for k in _TILES]
    if any(count[c] > _WINDOW // (k * k) for c, k in enumerate(_TILES)):
        return cls, nt
    copied = False
    # the classes whose halved bucket saves most padding first
    for c in sorted(range(C), key=lambda c: -bucket[c] * weight[c]):
        target = bucket[c] // 2   # power-of-two buckets up to _COARSE_ITEMS (the fine ones above pad little)
        need = int(count[c]) - target
        # worth it when the padding saved (~4 ns a unit) beats the search (~30 ns a candidate, twice
        # for a second class tried): 4 * target * weight >= 2 * 30 * ntri
        if bucket[c] > _COARSE_ITEMS or target < 512 or need <= 0 or target * weight[c] < 16 * ntri[c]:
            continue
        if not copied:
            cls, nt, copied = np.array(cls, np.int32), np.array(nt, np.int64), True
            nx, ny = (np.asarray(b, np.int64) for b in boxes())
        idx = np.nonzero(cls == c)[0]
        gain = nt[idx]
        for c2 in sorted(range(C), key=lambda c2: -(bucket[c2] - count[c2])):   # the most padding to fill first
            slack = bucket[c2] - int(count[c2])
            if c2 == c or slack <= 0:
                continue
            add = _box_tiles(nx[idx], ny[idx], _TILES[c2])
            # fewest items added per item removed first: an int16 key (numpy's stable sort of it is a radix sort)
            key = np.minimum(add * 64 // np.maximum(gain, 1), 32767).astype(np.int16)
            order = np.argsort(key, kind="stable")
            g = np.cumsum(gain[order])
            n = int(np.searchsorted(g, need)) + 1   # the fewest triangles that remove `need` items
            if n > len(order):
                break   # the class cannot get there
            added = int(add[order[:n]].sum())
            if added <= slack:
                moved = idx[order[:n]]
                cls[moved], nt[moved] = c2, add[order[:n]]
                count[c] -= int(g[n - 1])
                count[c2] += added
                bucket[c] = _item_bucket(count[c])
                break
    return cls, nt


def _concrete(a, name):
    if isinstance(a, jax.core.Tracer):
        raise LookdevError(
            f"rasterize needs concrete `{name}` (it bins triangles outside jit); call it outside "
            "jit/grad and use raster.barycentrics(clip, faces, tri_id) for gradients w.r.t. clip"
        )
    return np.asarray(a)


def to_device(a, dtype=None) -> jax.Array:
    """A host array on the default device, as ``jnp.asarray(a, dtype)`` gives it, without the
    per-shape ``stage`` / ``convert_element_type`` program that jnp.asarray compiles for each
    new shape (some 20 tiny XLA compiles, ~1 s, in a cold 1.3M-triangle render). The dtype
    conversion runs in numpy (the same round-to-nearest as XLA's); without ``dtype``, the dtype
    jnp.asarray gives (float64 -> float32 and int64 -> int32 unless x64 is on)."""
    if isinstance(a, jax.Array) and (dtype is None or a.dtype == dtype):
        return a
    a = np.asarray(a)
    return jax.device_put(a.astype(jax.dtypes.canonicalize_dtype(a.dtype) if dtype is None else dtype, copy=False))


def _clip_polygon(poly: np.ndarray) -> np.ndarray:
    """Clip a convex polygon (n,4) in clip space against z + w >= 0 and w >= tiny."""
    for plane in (lambda p: p[:, 2] + p[:, 3], lambda p: p[:, 3] - 1e-12):
        if len(poly) == 0:
            return poly
        d = plane(poly)
        out = []
        n = len(poly)
        for i in range(n):
            a, b = poly[i], poly[(i + 1) % n]
            da, db = d[i], d[(i + 1) % n]
            if da >= 0:
                out.append(a)
            if (da >= 0) != (db >= 0):
                t = da / (da - db)
                out.append(a + t * (b - a))
        poly = np.asarray(out, dtype=np.float64).reshape(-1, 4)
    return poly


def _near_triangles(clip: np.ndarray, faces: np.ndarray, nearbad: np.ndarray, H: int, W: int):
    """Host-side clipping of the (rare) triangles crossing the near / eye plane.

    Returns screen-space sub-triangles X, Y, Z (3, E) float32 and their original face ids (E,).
    """
    cand = np.nonzero(nearbad[faces].any(axis=1))[0]
    xs, ys, zs, ids = [], [], [], []
    for f in cand:
        poly = _clip_polygon(clip[faces[f]].astype(np.float64))
        if len(poly) < 3:
            continue
        w = poly[:, 3]
        sx = ((poly[:, 0] / w + 1.0) * (0.5 * W)).astype(np.float32)
        sy = ((1.0 - poly[:, 1] / w) * (0.5 * H)).astype(np.float32)
        sz = (poly[:, 2] / w).astype(np.float32)
        for t in range(1, len(poly) - 1):
            sel = [0, t, t + 1]
            xs.append(sx[sel])
            ys.append(sy[sel])
            zs.append(sz[sel])
            ids.append(f)
    if not ids:
        e = np.zeros((3, 0), np.float32)
        return e, e, e, np.zeros((0,), np.int32)
    return np.stack(xs, 1), np.stack(ys, 1), np.stack(zs, 1), np.asarray(ids, np.int32)


@partial(jax.jit, static_argnames=("cull",))
def _tri_setup(clip, faces, ex, ex_id, hw, *, cull):
    """Per-triangle coverage data, structure-of-arrays (column gathers are ~7x faster on CPU).

    clip (Vp,4) f32; faces (Fp,3) i32 (padding faces are degenerate); ex (3, 3, Ep) f32 extra
    screen-space triangles [X; Y; Z] from host near-plane clipping, ex_id (Ep,) i32 their
    original face ids (-1: unused slot); hw (2,) i32 the image's (H, W), an argument rather than
    static (why: one compiled program serves every resolution of a mesh bucket: a fit's G-buffers
    and Gummi maps, a render's final G-buffer).
    Returns table: tuple of 15 (T,) f32 = edge e (opposite vertex e) at 4e..4e+3
    [ax, ay, s*dx, s*dy], then the three vertex NDC depths; meta: tuple (j0, i0, nx) (T,) i32
    (bounding box of pixel centres); orig (T,) i32 the face id of each row; tiles: tuple of
    (T,) i32 [tile class (index into _TILES, -1 = no pixels), tiles of that class covering the
    box, the box's width nx and height ny in pixels], then (2, len(_TILES)) i32 the work items
    and the triangles of each class (for :func:`_rebalance`). T = Fp + Ep.
    """
    x, y, z, w = clip[:, 0], clip[:, 1], clip[:, 2], clip[:, 3]
    code = (
        (x > w).astype(jnp.int32)
        | ((x < -w).astype(jnp.int32) << 1)
        | ((y > w).astype(jnp.int32) << 2)
        | ((y < -w).astype(jnp.int32) << 3)
        | ((z > w).astype(jnp.int32) << 4)
        | ((z < -w).astype(jnp.int32) << 5)
        | (((z < -w) | (w <= 0)).astype(jnp.int32) << 6)  # needs clipping: handled on the host
    )
    H, W = hw[0], hw[1]
    ws = jnp.where(w > 0, w, 1.0)
    sx = (x / ws + 1.0) * (0.5 * W.astype(jnp.float32))
    sy = (1.0 - y / ws) * (0.5 * H.astype(jnp.float32))
    zn = z / ws
    f = [faces[:, i] for i in range(3)]
    c = [code[v] for v in f]
    ok = ((c[0] & c[1] & c[2] & 63) == 0) & (((c[0] | c[1] | c[2]) & 64) == 0)
    def cat(a, b):
        return jnp.concatenate([a, b])

    X = [cat(sx[f[i]], ex[0, i]) for i in range(3)]
    Y = [cat(sy[f[i]], ex[1, i]) for i in range(3)]
    Z = [cat(zn[f[i]], ex[2, i]) for i in range(3)]
    # materialised once (barriers): otherwise XLA:CPU recomputes the corner gathers inside each of
    # the ~40 fusions that read them (set-up compile ~0.95 -> 0.86 s, run 125 -> 95 ms at 1.3M
    # triangles; the same bits)
    X, Y, Z = jax.lax.optimization_barrier((X, Y, Z))
    keep = cat(ok, ex_id >= 0)
    # padding faces keep their own index: they are degenerate and never cover
    orig = cat(jnp.arange(faces.shape[0], dtype=jnp.int32), ex_id)

    area2 = (X[1] - X[0]) * (Y[2] - Y[0]) - (Y[1] - Y[0]) * (X[2] - X[0])  # > 0: clockwise in NDC
    keep &= (area2 != 0) & jnp.isfinite(area2) & jnp.isfinite(Z[0] + Z[1] + Z[2])
    if cull == "back":  # front = counter-clockwise in NDC = area2 < 0 here (y points down)
        keep &= area2 < 0
    elif cull == "front":
        keep &= area2 > 0
    sgn = jnp.where(area2 > 0, 1.0, -1.0)
    table = []
    for e in range(3):
        j, k = (e + 1) % 3, (e + 2) % 3
        swap = (X[k] < X[j]) | ((X[k] == X[j]) & (Y[k] < Y[j]))
        ax, ay = jnp.where(swap, X[k], X[j]), jnp.where(swap, Y[k], Y[j])
        bx, by = jnp.where(swap, X[j], X[k]), jnp.where(swap, Y[j], Y[k])
        s = jnp.where(swap, -sgn, sgn)
        table += [ax, ay, s * (bx - ax), s * (by - ay)]  # identical bits for both neighbours
    table += Z

    def rng(lo, hi, n):
        a = jnp.clip(jnp.ceil(lo - 0.5 - _BBOX_EPS), 0, n)
        b = jnp.clip(jnp.floor(hi - 0.5 + _BBOX_EPS), -1, n - 1)
        a = jnp.where(jnp.isfinite(a), a, 0).astype(jnp.int32)
        b = jnp.where(jnp.isfinite(b), b, -1).astype(jnp.int32)
        return a, b - a + 1

    j0, nx = rng(jnp.minimum(jnp.minimum(X[0], X[1]), X[2]), jnp.maximum(jnp.maximum(X[0], X[1]), X[2]), W)
    i0, ny = rng(jnp.minimum(jnp.minimum(Y[0], Y[1]), Y[2]), jnp.maximum(jnp.maximum(Y[0], Y[1]), Y[2]), H)
    keep &= (nx > 0) & (ny > 0)
    nx, ny, keep = jax.lax.optimization_barrier((nx, ny, keep))
    # tile size per triangle: minimise the modelled cost (per-tile gathers + per-pixel tests)
    best_cost = jnp.full(nx.shape, jnp.inf, jnp.float32)
    cls = jnp.zeros(nx.shape, jnp.int32)
    ntiles = jnp.zeros(nx.shape, jnp.int32)
    for c, k in enumerate(_TILES):
        n_k = _box_tiles(nx, ny, k)
        cost = n_k.astype(jnp.float32) * (_TILE_COST + k * k)
        better = cost < best_cost
        best_cost = jnp.where(better, cost, best_cost)
        cls = jnp.where(better, c, cls)
        ntiles = jnp.where(better, n_k, ntiles)
    # (two outputs: stacked into one array, XLA:CPU computed them 7x slower at 82k triangles)
    cls, ntiles = jnp.where(keep, cls, -1), jnp.where(keep, ntiles, 0)
    # per class: work items and triangles (for _rebalance)
    per_class = jnp.zeros((2, len(_TILES)), jnp.int32).at[:, jnp.maximum(cls, 0)].add(
        jnp.stack([ntiles, keep.astype(jnp.int32)]))
    tiles = (cls, ntiles, nx, ny, per_class)
    return tuple(table), (j0, i0, jnp.maximum(nx, 1)), orig, tiles


# ----------------------------------------------------------------------------- kernels (jit)


def _cover(table, meta, items, orig, floor, depth_eps, k, H, W):
    """Coverage and depth-id keys of k x k pixel tiles (call under jax.enable_x64: int64 keys).

    items (2, N) i32 [tri, local tile number within the triangle's box]; the tile origin is
    (j0 + k * (local % tx), i0 + k * (local // tx)), tx = ceil(nx / k), shifted back on screen.
    Per-tile gathers (column gathers: fast on CPU) are amortised over the tile's k*k pixels.
    orig (T,) i32 original face id per table row; floor (H + _PAD, W + _PAD) f32 depth floor.
    Returns origin (N, 2) i32 [row, col] of each tile and key (N, k, k) i64 =
    _depth_key(z, orig[tri]) where the pixel is covered, _EMPTY_KEY elsewhere.
    """
    tri, local = items[0], items[1]
    if k == 1:
        x0, y0 = meta[0][tri], meta[1][tri]
        x0 = x0 + local % meta[2][tri]
        y0 = y0 + local // meta[2][tri]
    else:
        tx = (meta[2][tri] + k - 1) // k
        ty_off = local // tx
        x0 = meta[0][tri] + k * (local - ty_off * tx)
        y0 = meta[1][tri] + k * ty_off
        # keep the tile on screen; an overlap only repeats a candidate of the same triangle
        # (H, W: the image's size, ints or traced scalars; the key buffer may be larger)
        x0 = jnp.clip(x0, 0, jnp.maximum(W - k, 0))
        y0 = jnp.clip(y0, 0, jnp.maximum(H - k, 0))
    d = [table[r][tri][:, None] for r in range(15)]
    o = jnp.arange(k * k, dtype=jnp.int32)
    px = x0[:, None] + (o % k)[None, :]
    py = y0[:, None] + (o // k)[None, :]
    fx = px.astype(jnp.float32) + 0.5
    fy = py.astype(jnp.float32) + 0.5
    inside = (px < W) & (py < H)
    E = []
    for e in range(3):
        ax, ay, dx, dy = d[4 * e: 4 * e + 4]
        Ee = dx * (fy - ay) - dy * (fx - ax)
        tie = (dy < 0) | ((dy == 0) & (dx > 0))  # inward normal (-dy, dx) lexicographically > 0
        inside &= (Ee > 0) | ((Ee == 0) & tie)
        E.append(Ee)
    den = jnp.where(inside, E[0] + E[1] + E[2], 1.0)
    z = (E[0] * d[12] + E[1] * d[13] + E[2] * d[14]) / den  # convex combination: robust for slivers
    origin = jnp.stack([y0, x0], 1)
    # the floor under each tile: one k x k window per tile, like the key scatter
    dn = jax.lax.GatherDimensionNumbers(offset_dims=(1, 2), collapsed_slice_dims=(), start_index_map=(0, 1))
    fl = jax.lax.gather(floor, origin, dn, (k, k), mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS)
    valid = inside & (z >= -1.0) & (z <= 1.0) & (z > fl.reshape(-1, k * k) + depth_eps)
    key = jnp.where(valid, _depth_key(z, orig[tri][:, None]), _EMPTY_KEY)  # the id per tile, not per pixel
    return origin, key.reshape(-1, k, k)


# Depth test and tie-break in ONE int64 scatter-min (instead of a float scatter-min, a gather
# and an id scatter-max): key = (order-preserving int32 of z) << 32 | (2^32 - 1 - id), so the
# smallest key is the nearest fragment and, among equal depths, the largest id. The z bits come
# back exactly (depth peeling compares them). Needs jax.enable_x64 around tracing and calls.
_EMPTY_KEY = 0x7FFFFFFF << 32  # above every key of a depth in [-1, 1]; its low word decodes to id -1
_LO = 0 if sys.byteorder == "little" else 1  # the low 32-bit word of an int64 bitcast to 2 x int32


def _depth_key(z, ids):
    """(...) f32 NDC depth (finite) and (...) i32 id >= 0 -> (...) i64 key (see above)."""
    b = jax.lax.bitcast_convert_type(z, jnp.int32)
    b = jnp.where(b == np.int32(-2 ** 31), 0, b)  # -0.0 -> +0.0 (they tie); in bits: XLA folds z + 0.0
    s = b ^ ((b >> 31) & 0x7FFFFFFF)  # float order == signed int order (an involution)
    return (s.astype(jnp.int64) << 32) | (0xFFFFFFFF - ids.astype(jnp.int64))


_PAD = max(_TILES)  # the key buffer is (H + _PAD, W + _PAD): every tile's window fits in it


def _key_min(kbuf, origin, key):
    """kbuf (H + _PAD, W + _PAD) i64; origin (N, 2) i32 [row, col] of each tile; key (N, k, k)
    i64 (_EMPTY_KEY where a pixel is not covered). One k x k window per tile: the loop runs per
    tile, not per pixel (2-3x faster than a scatter of single pixels on XLA:CPU)."""
    dn = jax.lax.ScatterDimensionNumbers(update_window_dims=(1, 2), inserted_window_dims=(),
                                         scatter_dims_to_operand_dims=(0, 1))
    return jax.lax.scatter_min(kbuf, origin, key, dn, mode=jax.lax.GatherScatterMode.PROMISE_IN_BOUNDS)


def _key_decode(kbuf):
    """(...) i64 keys -> tri (...) i32 (-1 empty), depth (...) f32 (+inf empty).

    In 32-bit words (a bitcast, no 64-bit arithmetic): fused into the barycentrics' loop,
    64-bit ops there made LLVM round that loop's float maths differently (1 ulp) from
    barycentrics() under jit."""
    words = jax.lax.bitcast_convert_type(kbuf, jnp.int32)
    tri = ~words[..., _LO]  # = id; -1 for the empty key
    s = words[..., 1 - _LO]
    z = jax.lax.bitcast_convert_type(s ^ ((s >> 31) & 0x7FFFFFFF), jnp.float32)
    return tri, jnp.where(tri >= 0, z, jnp.inf)


def barycentrics(clip, faces, tri_id):
    """Perspective-correct barycentrics of `tri_id`'s triangles at the pixel centres.

    Differentiable w.r.t. `clip` (jit/grad friendly; the triangle ids are held fixed).

    Args:
      clip: (V, 4) float32 clip-space vertices.
      faces: (F, 3) int32.
      tri_id: (H, W) int32, -1 where empty (e.g. Raster.tri_id).
    Returns:
      (H, W, 2) float32 weights of vertices 1 and 2; 0 where tri_id < 0.
    """
    clip = jnp.asarray(clip, jnp.float32)
    faces = jnp.asarray(faces, jnp.int32)
    H, W = tri_id.shape
    valid = tri_id >= 0
    t = jnp.maximum(tri_id, 0)
    fv = [faces[:, i][t] for i in range(3)]  # column gathers (fast on CPU)
    xn = (jnp.arange(W, dtype=jnp.float32) + 0.5) / W * 2.0 - 1.0
    yn = 1.0 - (jnp.arange(H, dtype=jnp.float32) + 0.5) / H * 2.0
    # translate so the pixel's ray is the w axis: b is orthogonal to X' and Y' -> b ~ X' x Y'
    Xp, Yp = [], []
    for v in fv:
        wv = clip[:, 3][v]
        Xp.append(clip[:, 0][v] - xn[None, :] * wv)
        Yp.append(clip[:, 1][v] - yn[:, None] * wv)
    u0 = Xp[1] * Yp[2] - Xp[2] * Yp[1]
    u1 = Xp[2] * Yp[0] - Xp[0] * Yp[2]
    u2 = Xp[0] * Yp[1] - Xp[1] * Yp[0]
    s = u0 + u1 + u2
    ok = valid & (s != 0)
    s = jnp.where(ok, s, 1.0)
    b = jnp.stack([u1 / s, u2 / s], axis=-1)
    return jnp.where(ok[..., None], b, 0.0)


def _finish(clip, faces, kbuf, H, W, with_bary):
    tri, depth = _key_decode(kbuf[:H, :W])
    if with_bary:
        bary = barycentrics(clip, faces, tri)
    else:
        bary = jnp.zeros((H, W, 2), jnp.float32)
    return Raster(tri, bary, depth)


@partial(jax.jit, static_argnames=("sizes", "H", "W", "with_bary"))
def _raster_one(table, meta, items, orig, floor, depth_eps, clip, faces, hw, *, sizes, H, W, with_bary):
    """Everything in one kernel: items (2, sum(sizes)) holds the work items of each tile class
    in turn, sizes[c] of class c (one array: one host-to-device copy). (H, W): the key buffer's
    size (static); hw (2,) i32: the image's, at most that (an argument: one program for a
    plan's views of every size; their barycentrics are computed at each view's own size,
    ``with_bary`` False here, see _raster)."""
    offs = np.cumsum((0,) + sizes)
    cover = [_cover(table, meta, items[:, offs[c]: offs[c + 1]], orig, floor, depth_eps, k, hw[0], hw[1])
             for c, k in enumerate(_TILES)]
    # one scatter (fewer fusions: compile time matters as much as run time here)
    kbuf = jnp.full((H + _PAD, W + _PAD), _EMPTY_KEY, jnp.int64)
    for origin, key in cover:
        kbuf = _key_min(kbuf, origin, key)
    return _finish(clip, faces, kbuf, H, W, with_bary)


def _raster_one_stored(args, sizes, H, W, with_bary) -> Raster:
    """:func:`_raster_one` from the exported-program cache when it is on (compile_cache.stored_call):
    its trace and lowering (four tile classes of :func:`_cover`) cost a warm process ~0.3 s per
    program, and a fit rasterises at four to five shapes (issue 14). Call under jax.enable_x64."""
    from ..compile_cache import stored_call

    return Raster(*stored_call("raster-one", lambda *a: tuple(_raster_one(*a, sizes=sizes, H=H, W=W, with_bary=with_bary)),
                               (sizes, H, W, with_bary), args))


@partial(jax.jit, static_argnames=("k", "H", "W"), donate_argnames=("kbuf",))
def _pass1(table, meta, items, orig, floor, depth_eps, kbuf, *, k, H, W):
    """One window of work items of tile class k into the key buffer (the windowed path)."""
    return _key_min(kbuf, *_cover(table, meta, items, orig, floor, depth_eps, k, H, W))


_finish_jit = jax.jit(_finish, static_argnames=("H", "W", "with_bary"))


def _resolution(resolution):
    try:
        H, W = (int(v) for v in resolution)
    except Exception as exc:  # noqa: BLE001
        raise LookdevError(f"resolution must be (H, W), got {resolution!r}") from exc
    if H <= 0 or W <= 0:
        raise LookdevError(f"resolution must be positive, got {resolution!r}")
    return H, W


def _pad_bucket(a: np.ndarray, n: int, fill) -> np.ndarray:
    out = np.full((n,) + a.shape[1:], fill, a.dtype)
    out[: len(a)] = a
    return out


def _raster(clip, faces, resolution, depth_floor, cull, depth_eps, with_bary, min_items=None, sizes_only=False):
    H, W = _resolution(resolution)
    Hb, Wb = H, W   # the key buffer (a plan's may be larger: one program for its views of every size)
    planned = isinstance(min_items, Plan)
    if planned:
        Hb, Wb = (int(v) for v in min_items.size)
        if Hb < H or Wb < W:
            raise LookdevError(f"raster plan buffer {(Hb, Wb)} is smaller than the view {(H, W)}")
        min_items = min_items.items
    if cull not in (None, "back", "front"):
        raise LookdevError(f"cull must be None, 'back' or 'front', got {cull!r}")
    clip_np = _concrete(clip, "clip").astype(np.float32)
    faces_np = _concrete(faces, "faces")
    if clip_np.ndim != 2 or clip_np.shape[1] != 4:
        raise LookdevError(f"clip must be (V, 4), got shape {clip_np.shape}")
    if faces_np.ndim != 2 or faces_np.shape[1] != 3:
        raise LookdevError(f"faces must be (F, 3), got shape {faces_np.shape}")
    faces_np = faces_np.astype(np.int32)
    V, F = clip_np.shape[0], faces_np.shape[0]
    if F and (faces_np.min() < 0 or faces_np.max() >= V):
        raise LookdevError(f"faces index outside [0, {V})")
    if not np.all(np.isfinite(clip_np)):
        raise LookdevError("clip contains NaN / inf")

    # pad to size buckets so compiled kernels are reused across similar meshes; padding
    # faces are degenerate (0, 0, 0) and never cover
    Vp, Fp = _bucket(V + 1, 2048), _bucket(F + 1, 2048)
    cp = np.zeros((Vp, 4), np.float32)
    cp[:V] = clip_np
    cp[V:, 3] = 1.0
    fp = _pad_bucket(faces_np, Fp, 0)
    nearbad = (clip_np[:, 2] < -clip_np[:, 3]) | (clip_np[:, 3] <= 0)
    if nearbad.any():
        ex_x, ex_y, ex_z, ex_id = _near_triangles(clip_np, faces_np, nearbad, H, W)
    else:
        ex_x = ex_y = ex_z = np.zeros((3, 0), np.float32)
        ex_id = np.zeros((0,), np.int32)
    Ep = _bucket(len(ex_id), 16)  # always >= 16 slots: no recompile when a mesh starts to need clipping
    n_ex = len(ex_id)
    if n_ex:
        ex = np.zeros((3, 3, Ep), np.float32)
        ex[0, :, :n_ex], ex[1, :, :n_ex], ex[2, :, :n_ex] = ex_x, ex_y, ex_z
        ex, ex_id = to_device(ex), to_device(_pad_bucket(ex_id, Ep, -1))
    else:  # the usual case: nothing to clip
        ex = _constant(np.zeros, (3, 3, Ep), np.float32)
        ex_id = _constant(np.full, (Ep,), np.int32, -1)
    clip_j, faces_j = to_device(cp), to_device(fp)

    hw = to_device(np.array([H, W], np.int32))
    table, meta, orig_j, tiles = _tri_setup(clip_j, faces_j, ex, ex_id, hw, cull=cull)
    if depth_floor is not None:
        df = np.asarray(depth_floor, np.float32)
        if df.shape != (H, W):
            raise LookdevError(f"depth_floor must be (H, W) = {(H, W)}, got {df.shape}")

    def floor_at(Hf, Wf):   # the depth floor over an (Hf + _PAD, Wf + _PAD) key buffer
        if depth_floor is None:
            return _constant(np.full, (Hf + _PAD, Wf + _PAD), np.float32, -np.inf)
        # padded on the host: a jitted pad was one more XLA compile per resolution (~0.3 s each,
        # three in an empty-cache fit: the view-depth and thickness peels; issue 14)
        return to_device(np.pad(df, ((0, Hf + _PAD - H), (0, Wf + _PAD - W)), constant_values=-np.inf))
    eps = _constant(np.full, (), np.float32, depth_eps)
    dummy = F  # a padding face: degenerate, never covers

    # work items (tri, local tile number), grouped by tile class, triangles in increasing order
    cls_np, nt_np, per_class = jax.device_get((tiles[0], tiles[1], tiles[4]))
    cls_np, nt_np = _rebalance(cls_np, nt_np, lambda: jax.device_get(tiles[2:4]), per_class)
    sel = np.nonzero(cls_np >= 0)[0]
    c_sel = cls_np[sel]
    sel = sel[np.argsort(c_sel, kind="stable")].astype(np.int32)
    n_t = nt_np[sel].astype(np.int64)
    tri_all = np.repeat(sel, n_t)
    cum = np.concatenate([[0], np.cumsum(n_t)])
    local_all = (np.arange(len(tri_all), dtype=np.int64) - np.repeat(cum[:-1], n_t)).astype(np.int32)
    # class c's items are tri_all[tile_end[c]: tile_end[c + 1]]
    tile_end = cum[np.concatenate([[0], np.cumsum(np.bincount(c_sel, minlength=len(_TILES)))])]
    work = []  # (class index, start, stop, padded size) into tri_all / local_all
    for c, k in enumerate(_TILES):
        a, b = int(tile_end[c]), int(tile_end[c + 1])
        if b == a:
            continue
        # windows bound the memory per launch; equal windows, so every window of a class pads
        # to one bucket: one compile per class
        per = max(1, _WINDOW // (k * k))
        n_win = -(-(b - a) // per)
        per = -(-(b - a) // n_win)
        for i in range(a, b, per):
            work.append((c, i, min(i + per, b), _item_bucket(per)))

    def padded(pieces):  # [(start, stop, size)] -> (2, sum(size)) items on the device, dummy-padded
        out = np.zeros((2, sum(n for _, _, n in pieces)), np.int32)
        out[0] = dummy
        o = 0
        for i, j, n in pieces:
            out[0, o: o + j - i], out[1, o: o + j - i] = tri_all[i:j], local_all[i:j]
            o += n
        return to_device(out)

    # the int64 depth-id keys (see _depth_key); the switch is thread-local (the fit builds its
    # photos' static data in threads: they keep tracing in 32 bits)
    with jax.enable_x64(True):
        classes = [c for c, *_ in work]
        if len(set(classes)) != len(classes):   # a class in windows (a huge view): no plan applies
            if sizes_only:
                return None
            floor = floor_at(H, W)
            kbuf = to_device(np.full((H + _PAD, W + _PAD), _EMPTY_KEY, np.int64))
            for c, i, j, n in work:
                kbuf = _pass1(table, meta, padded([(i, j, n)]), orig_j, floor, eps, kbuf, k=_TILES[c], H=H, W=W)
            return _finish_jit(clip_j, faces_j, kbuf, H=H, W=W, with_bary=with_bary)
        # at most one window per class: one kernel
        pieces = {c: (i, j, n) for c, i, j, n in work}
        pieces = [pieces.get(c, (0, 0, 512)) for c in range(len(_TILES))]
        if min_items is not None:   # more dummy items: the program of a plan's other views
            pieces = [(i, j, max(n, int(m))) for (i, j, n), m in zip(pieces, min_items)]
        if sizes_only:
            return tuple(n for *_, n in pieces)
        r = _raster_one_stored((table, meta, padded(pieces), orig_j, floor_at(Hb, Wb), eps, clip_j, faces_j, hw),
                               tuple(n for *_, n in pieces), Hb, Wb, with_bary and not planned)
    if not planned:
        return r
    # a plan's view: its corner of the buffer, on the host (a device slice would be one more
    # compile per shape; every caller reads the arrays on the host), and its barycentrics at its
    # own size (pixel centres as a constant of the program: the same bits as unplanned)
    tri, depth = np.asarray(r.tri_id)[:H, :W], np.asarray(r.depth)[:H, :W]
    if with_bary:
        bary = np.asarray(_barycentrics_jit(clip_j, faces_j, to_device(np.ascontiguousarray(tri))))
    else:
        bary = np.zeros((H, W, 2), np.float32)
    return Raster(tri, bary, depth)


_barycentrics_jit = jax.jit(barycentrics)


_CONSTANTS: dict = {}


def _constant(make, shape, dtype, *fill):
    """A cached device array ``make(shape, *fill, dtype)`` (inputs that are the same every call:
    no host copy and transfer per call; a few entries, the latest shapes)."""
    key = (make.__name__, shape, np.dtype(dtype).str, *(float(v) for v in fill))
    a = _CONSTANTS.get(key)
    if a is None:
        if len(_CONSTANTS) >= 16:
            _CONSTANTS.clear()
        a = _CONSTANTS[key] = to_device(make(shape, *fill, dtype=dtype))
    return a


def tile_items(clip, faces, resolution, cull=None) -> tuple[int, ...] | None:
    """The work items per tile class (``_TILES`` order, padded) of :func:`rasterize`'s one kernel
    for this view; None for a view so large that it runs in windows (``min_items`` does not apply).

    A compiled raster program is one per (resolution, these sizes): two views whose counts fall
    in different power-of-two buckets compile two. Rasterized with ``min_items`` = the elementwise
    maximum of their ``tile_items``, views share one, and with a :class:`Plan` of those items and
    the largest view's size, views of every size do (``shading.static.raster_plan`` plans a
    fit's camera and light views so; issue 14). Costs the triangle setup and the binning, not the kernel."""
    return _raster(clip, faces, resolution, None, cull, 1e-6, True, sizes_only=True)


def rasterize(clip, faces, resolution, depth_floor=None, cull=None, depth_eps=1e-6, min_items=None,
              bary: bool = True) -> Raster:
    """Rasterize triangles (binned; deterministic).

    Args:
      clip: (V, 4) float32 clip-space vertex positions (OpenGL convention), concrete (not traced).
      faces: (F, 3) int32 vertex indices.
      resolution: (H, W).
      depth_floor: optional (H, W) float32; only fragments with NDC depth > depth_floor + depth_eps
        count (depth peeling: pass the previous layer's Raster.depth to get the next layer;
        +inf in depth_floor means nothing further at that pixel).
      cull: None (rasterize both sides, default), 'back' or 'front' (front = CCW in NDC).
      depth_eps: see depth_floor.
      min_items: optional per tile class, at least this many work items in the kernel (dummy
        items cover nothing: the same Raster); see :func:`tile_items`. Or a :class:`Plan` (a
        raster plan's entry): its items, into its larger key buffer (the same Raster, as host
        arrays).
      bary: False when the caller reads only ids and depths (a depth peel): bary is then 0.
    Returns:
      Raster(tri_id (H,W) int32 [-1 empty], bary (H,W,2) float32 [weights of vertices 1, 2,
      perspective-correct], depth (H,W) float32 [NDC z, +inf empty]). Row 0 = top of the image.
      Fragments outside the near/far planes are dropped. Ties in depth go to the larger id.
      `bary` is computed from `clip` but carries no gradient here (binning runs in numpy);
      use barycentrics(clip, faces, rast.tri_id) for gradients w.r.t. clip.
    """
    return _raster(clip, faces, resolution, depth_floor, cull, depth_eps, bool(bary), min_items)


def rasterize_depth(clip, faces, resolution, depth_floor=None, cull=None, depth_eps=1e-6):
    """Depth-only rasterization (shadow maps): (H, W) float32 NDC z, +inf where empty.

    Build `clip` from a light's view: camera.to_clip(vertices, view, proj) with an
    orthographic or perspective `proj`; compare with camera.project(points, view, proj, H, W).
    """
    return _raster(clip, faces, resolution, depth_floor, cull, depth_eps, False).depth


def peel(render_fn, max_layers: int, first=None):
    """The depth-peeling loop: ``render_fn(depth_floor)`` returns a tuple whose first item is an
    (H, W) depth (+inf where empty); it is called with None, then with the previous layer's
    depth, until ``max_layers`` layers or a layer with no finite texel. Returns the list of the
    non-empty layers' tuples (possibly empty). ``depth_peel`` and gummi.peel_layers drive it.
    ``first``: layer 0's tuple when the caller already rendered it (a G-buffer's raster), so it
    is not rendered again."""
    layers = []
    floor = None
    for i in range(int(max_layers)):
        out = first if i == 0 and first is not None else render_fn(floor)
        d = out[0]
        if not bool(np.any(np.isfinite(np.asarray(d)))):
            break
        layers.append(out)
        floor = d
    return layers


def depth_peel(clip, faces, resolution, max_layers=8, cull=None, depth_eps=1e-6):
    """All depth layers along the view rays, nearest first.

    Returns (L, H, W) float32 NDC depth, L <= max_layers, +inf where a ray has fewer layers;
    stops early once no pixel has a further layer (e.g. thickness maps through closed meshes).
    """
    layers = peel(lambda floor: (rasterize_depth(clip, faces, resolution, depth_floor=floor, cull=cull,
                                                 depth_eps=depth_eps),), max_layers)
    if not layers:
        H, W = _resolution(resolution)
        return jnp.full((1, H, W), jnp.inf, jnp.float32)
    return jnp.stack([d for (d,) in layers])


# ----------------------------------------------------------------------------- interpolate


def interpolate(attr, rast: Raster, faces):
    """Interpolate per-vertex attributes at the pixels.

    Args:
      attr: (V, C) float32 per-vertex attributes (any channel order; kept as is).
      rast: Raster from rasterize (or with bary replaced by barycentrics(...) for clip gradients).
      faces: (F, 3) int32, the same faces given to rasterize.
    Returns:
      (H, W, C) float32; 0 where rast.tri_id == -1. Differentiable in attr and rast.bary.
    """
    def arr(a):  # jit takes arrays (and tracers) as they are; lists become one array
        return a if isinstance(a, (jax.Array, np.ndarray)) else np.asarray(a)

    return _interpolate(arr(attr), arr(rast.tri_id), arr(rast.bary), arr(faces))


@jax.jit
def _interpolate(attr, tri_id, bary, faces):
    # one program: called eagerly (rasterize + interpolate outside jit), its ~10 ops were
    # dispatched one by one, 7 ms at 256² against 0.25 ms jitted
    attr = attr.astype(jnp.float32)
    faces = faces.astype(jnp.int32)
    valid = tri_id >= 0
    f = faces[jnp.maximum(tri_id, 0)]  # (H, W, 3)
    a = attr[f]  # (H, W, 3, C)
    b1, b2 = bary[..., 0:1], bary[..., 1:2]
    out = a[..., 0, :] * (1.0 - b1 - b2) + a[..., 1, :] * b1 + a[..., 2, :] * b2
    return jnp.where(valid[..., None], out, 0.0)


# ----------------------------------------------------------------------------- antialias


class AATopology(NamedTuple):
    """Static edge structure of a mesh for antialias (numpy, from antialias_topology).

    edges (E, 2) int32 vertex ids; edge_faces (E, 2) int32 the faces on either side (-1: none,
    i.e. a boundary edge; edges shared by more than two faces are kept once per face as boundaries);
    opp (E,) int32 the vertex of edge_faces[:, 0] opposite the edge.
    """

    edges: np.ndarray
    edge_faces: np.ndarray
    opp: np.ndarray


class AASegments(NamedTuple):
    """Silhouette edge pieces to antialias (from antialias_segments): edge (S,) int32 index into
    AATopology.edges (-1 = padding), u (S, 2) float32 parameter range along the edge, each piece at
    most `max_len` pixels long along its major axis."""

    edge: jax.Array
    u: jax.Array
    slots: int


def antialias_topology(faces) -> AATopology:
    """Edge adjacency of `faces` (F, 3) for antialias; compute once per static mesh."""
    f = np.asarray(faces, np.int64).reshape(-1, 3)
    F = len(f)
    a = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])  # edge e of a face is opposite vertex e
    b = np.concatenate([f[:, 2], f[:, 0], f[:, 1]])
    o = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    face = np.tile(np.arange(F), 3)
    lo, hi = np.minimum(a, b), np.maximum(a, b)
    key = lo * (int(f.max(initial=0)) + 1) + hi
    order = np.argsort(key, kind="stable")
    ks = key[order]
    n = len(ks)
    new = np.ones(n, bool)
    new[1:] = ks[1:] != ks[:-1]
    gid = np.cumsum(new) - 1
    gsize = np.bincount(gid)[gid] if n else np.zeros(0, np.int64)
    first = new
    pair = (gsize == 2) & first
    single = gsize != 2
    # paired edges: one row with both faces
    i = np.nonzero(pair)[0]
    e_pair = np.stack([a[order[i]], b[order[i]]], 1)
    ef_pair = np.stack([face[order[i]], face[order[i + 1]]], 1)
    op_pair = o[order[i]]
    j = np.nonzero(single)[0]
    e_single = np.stack([a[order[j]], b[order[j]]], 1)
    ef_single = np.stack([face[order[j]], np.full(len(j), -1)], 1)
    op_single = o[order[j]]
    return AATopology(
        np.concatenate([e_pair, e_single]).astype(np.int32).reshape(-1, 2),
        np.concatenate([ef_pair, ef_single]).astype(np.int32).reshape(-1, 2),
        np.concatenate([op_pair, op_single]).astype(np.int32),
    )


def _primal(x):
    """Concrete value of x, looking through grad's linearize tracers; None under jit."""
    while isinstance(x, jax.core.Tracer) and hasattr(x, "primal"):
        x = x.primal
    return None if isinstance(x, jax.core.Tracer) else np.asarray(x)


def antialias_segments(clip, faces, topology: AATopology, resolution, max_len: float = 8.0) -> AASegments:
    """Silhouette edges of the mesh seen through `clip`, cut into pieces of <= max_len pixels.

    Needs a concrete clip (numpy or a jax array outside jit). Compute it once for a fixed camera
    and pass it to antialias when differentiating w.r.t. clip under jit; edges that become
    silhouettes only for the perturbed positions are then missed.
    """
    H, W = _resolution(resolution)
    c = np.asarray(clip, np.float64)
    f = np.asarray(faces, np.int64)
    det = np.linalg.det(c[f][..., [0, 1, 3]]) if len(f) else np.zeros(0)
    front = det > 0
    ef = topology.edge_faces
    sil = (ef[:, 1] < 0) | (front[ef[:, 0]] != front[np.maximum(ef[:, 1], 0)])
    v0, v1 = topology.edges[:, 0], topology.edges[:, 1]
    w0, w1 = c[v0, 3], c[v1, 3]
    sil &= (w0 > 0) & (w1 > 0)
    e = np.nonzero(sil)[0]
    w0s, w1s = c[v0[e], 3], c[v1[e], 3]
    dx = (c[v1[e], 0] / w1s - c[v0[e], 0] / w0s) * 0.5 * W
    dy = (c[v1[e], 1] / w1s - c[v0[e], 1] / w0s) * 0.5 * H
    L = np.maximum(np.abs(dx), np.abs(dy))
    # cull pieces entirely off screen coarsely: keep all (cheap), but split long edges
    nseg = np.maximum(1, np.ceil(L / max_len)).astype(np.int64)
    nseg = np.minimum(nseg, int(np.ceil(max(H, W) * 4 / max_len)) + 1)  # edges far off screen
    ed = np.repeat(e, nseg)
    start = np.repeat(np.cumsum(nseg) - nseg, nseg)
    k = np.arange(len(ed)) - start
    ns = np.repeat(nseg, nseg)
    u = np.stack([k / ns, (k + 1) / ns], 1).astype(np.float32)
    S = _bucket(len(ed), 64)
    edp = _pad_bucket(ed.astype(np.int32), S, -1)
    up = _pad_bucket(u, S, 0.0)
    seg_len = np.max(L / nseg) if len(L) else 0.0
    slots = int(np.ceil(min(seg_len, max_len))) + 2
    slots = 1 << max(1, (slots - 1).bit_length())  # bucket the static slot count too
    return AASegments(jnp.asarray(edp), jnp.asarray(up), slots)


def antialias(color, rast: Raster, clip, faces, topology: AATopology | None = None,
              segments: AASegments | None = None):
    """Analytic silhouette antialiasing (after Laine et al. 2020, nvdiffrast).

    Silhouette edges (boundary edges, and edges between a front- and a back-facing triangle)
    are walked in screen space: wherever one crosses the segment between two neighbouring
    pixel centres (horizontal neighbours for edges more vertical than horizontal, vertical
    neighbours otherwise) and the two pixels show different triangles with the far side
    behind the edge, the pixel containing the crossing is blended with its neighbour by
    the fraction of its width that the occluding surface covers. The blend weight depends on
    the projected edge position, so gradients reach the edge's vertices.

    Args:
      color: (H, W, C) float32 image (any channel order), e.g. shading of interpolate() output.
      rast: Raster of the same geometry and resolution.
      clip: (V, 4) float32 clip-space positions (the ones rasterized); gradients flow into them.
      faces: (F, 3) int32.
      topology: antialias_topology(faces); computed here when omitted (needs concrete faces).
      segments: antialias_segments(clip, faces, topology, (H, W)); computed here when omitted,
        which needs a concrete clip (fine under jax.grad; under jit pass it in).
    Returns:
      (H, W, C) float32, differentiable w.r.t. color and clip.
    """
    color = jnp.asarray(color, jnp.float32)
    H, W = color.shape[:2]
    if topology is None:
        topology = antialias_topology(_concrete(faces, "faces"))
    if segments is None:
        c = _primal(clip)
        fc = _primal(faces)
        if c is None or fc is None:
            raise LookdevError("antialias under jit needs segments=antialias_segments(clip, faces, topology, (H, W))")
        segments = antialias_segments(c, fc, topology, (H, W))
    return _antialias(color, rast.tri_id, rast.depth, jnp.asarray(clip, jnp.float32),
                      jnp.asarray(faces, jnp.int32), jnp.asarray(topology.edges), jnp.asarray(topology.edge_faces),
                      jnp.asarray(topology.opp), segments.edge, segments.u, slots=segments.slots)


@partial(jax.jit, static_argnames=("slots",))
def _antialias(color, tri, depth, clip, faces, edges, edge_faces, opp, seg_edge, seg_u, *, slots):
    H, W, C = color.shape
    w = clip[:, 3]
    wok = w > 0
    ws = jnp.where(wok, w, 1.0)
    sx = (clip[:, 0] / ws + 1.0) * (0.5 * W)
    sy = (1.0 - clip[:, 1] / ws) * (0.5 * H)
    zn = clip[:, 2] / ws

    valid = seg_edge >= 0
    e = jnp.maximum(seg_edge, 0)
    v0, v1, vo = edges[e, 0], edges[e, 1], opp[e]
    f0, f1 = edge_faces[e, 0], edge_faces[e, 1]

    def facing(fi):
        cf = clip[faces[fi]]  # (S, 3, 4)
        m = jnp.stack([cf[..., 0], cf[..., 1], cf[..., 3]], axis=-1)
        return jnp.linalg.det(m) > 0

    sil = (f1 < 0) | (facing(f0) != facing(jnp.maximum(f1, 0)))
    valid &= sil & wok[v0] & wok[v1] & wok[vo]
    x0, y0, x1, y1 = sx[v0], sy[v0], sx[v1], sy[v1]
    dx, dy = x1 - x0, y1 - y0
    vert = jnp.abs(dy) >= jnp.abs(dx)  # more vertical: crosses rows -> horizontal pixel pairs
    # major (m) / minor (q) coordinates
    m0, m1 = jnp.where(vert, y0, x0), jnp.where(vert, y1, x1)
    q0, q1 = jnp.where(vert, x0, y0), jnp.where(vert, x1, y1)
    nm, nq = jnp.where(vert, H, W), jnp.where(vert, W, H)
    dm = m1 - m0
    valid &= dm != 0
    dms = jnp.where(dm != 0, dm, 1.0)
    ma, mb = m0 + seg_u[:, 0] * dm, m0 + seg_u[:, 1] * dm
    mlo, mhi = jnp.minimum(ma, mb), jnp.maximum(ma, mb)
    # inside side: sign of the edge line function at the opposite vertex, and its slope along q
    g_opp = dx * (sy[vo] - y0) - dy * (sx[vo] - x0)
    slope = jnp.where(vert, -dy, dx)  # d g / d q
    inside_up = (g_opp * slope) > 0  # the inside pixel is at larger q

    r0 = jnp.ceil(mlo - 0.5)
    k = jnp.arange(slots, dtype=jnp.float32)
    r = r0[:, None] + k[None, :]  # (S, slots) row (or column) index
    mc = r + 0.5
    ok = valid[:, None] & (mc >= mlo[:, None]) & (mc < mhi[:, None]) & (r >= 0) & (r < nm[:, None])
    lam = (mc - m0[:, None]) / dms[:, None]
    qc = q0[:, None] + lam * (q1 - q0)[:, None]
    zc = zn[v0][:, None] + lam * (zn[v1] - zn[v0])[:, None]
    a = jnp.floor(qc - 0.5)  # lower pixel of the pair along q
    ok &= (a >= 0) & (a + 1 < nq[:, None])
    up = inside_up[:, None]
    qi = jnp.where(up, a + 1, a)  # inside pixel along q
    qo = jnp.where(up, a, a + 1)
    t = jnp.abs(qc - (qi + 0.5))  # distance from the inside pixel centre to the edge, in [0, 1]
    ri = jnp.clip(r, 0, jnp.maximum(nm[:, None] - 1, 0)).astype(jnp.int32)
    qi_i = jnp.clip(qi, 0, nq[:, None] - 1).astype(jnp.int32)
    qo_i = jnp.clip(qo, 0, nq[:, None] - 1).astype(jnp.int32)
    vv = vert[:, None]
    pi = jnp.where(vv, ri * W + qi_i, qi_i * W + ri)
    po = jnp.where(vv, ri * W + qo_i, qo_i * W + ri)
    tri_f, dep_f = tri.reshape(-1), depth.reshape(-1)
    ti, to = tri_f[pi], tri_f[po]
    ok &= (ti >= 0) & (ti != to) & (dep_f[po] > zc) & (dep_f[pi] <= dep_f[po])
    col = color.reshape(-1, C)
    ci, co = col[pi], col[po]
    over = t > 0.5
    wgt_o = jnp.where(ok & over, t - 0.5, 0.0)[..., None]  # inside surface spills into O
    wgt_i = jnp.where(ok & ~over, 0.5 - t, 0.0)[..., None]  # I is only partly covered
    hw = H * W
    out = jnp.concatenate([col, jnp.zeros((1, C), col.dtype)])
    out = out.at[jnp.where(ok & over, po, hw).reshape(-1)].add((wgt_o * (ci - co)).reshape(-1, C))
    out = out.at[jnp.where(ok & ~over, pi, hw).reshape(-1)].add((wgt_i * (co - ci)).reshape(-1, C))
    return out[:hw].reshape(H, W, C)


def downsample(img, k: int):
    """Box-filter an (H*k, W*k, C) image to (H, W, C) (supersampling antialiasing)."""
    img = jnp.asarray(img)
    Hk, Wk = img.shape[:2]
    if Hk % k or Wk % k:
        raise LookdevError(f"image size {(Hk, Wk)} is not divisible by k={k}")
    return img.reshape(Hk // k, k, Wk // k, k, *img.shape[2:]).mean(axis=(1, 3))

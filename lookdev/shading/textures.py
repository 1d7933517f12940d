"""Procedural food textures in object space (course notes, chapter 2 section 4).

* ``cellular``: 3D Worley / Voronoi F1 and F2 on a jittered grid (one feature point per unit
  cell, 27-cell search), a deterministic integer hash (no RNG state, same on every machine);
  ``smooth_f1`` the same features' F1 through a smooth minimum (the bread crumb's bubbles).
* ``fbm``: fractal sum of 3D gradient (Perlin-style, quintic fade) noise, roughly in [-1, 1].
* ``jitter``: per-object hue / value offsets from a SHA-256 of the object name (not Python's
  salted ``hash()``), applied in Oklab (hue = rotation of (a, b), value = scale of L).

All functions take (N,3) positions (numpy or JAX), return float32, are NaN-free, and are
differentiable w.r.t. their amplitude parameters (not necessarily w.r.t. position).
"""
from __future__ import annotations

import functools
import hashlib

import jax

import jax.numpy as jnp
import numpy as np

_U32 = jnp.uint32


def _hash_u32(ix, iy, iz, seed):
    """Deterministic 32-bit hash of integer cell coordinates (PCG-style mixing)."""
    h = (ix.astype(_U32) * _U32(0x8DA6B343) ^ iy.astype(_U32) * _U32(0xD8163841)
         ^ iz.astype(_U32) * _U32(0xCB1AB31F) ^ _U32(seed & 0xFFFFFFFF) * _U32(0x9E3779B1))
    h = h ^ (h >> _U32(16))
    h = h * _U32(0x7FEB352D)
    h = h ^ (h >> _U32(15))
    h = h * _U32(0x846CA68B)
    return h ^ (h >> _U32(16))


def _u01(h):
    return (h >> _U32(8)).astype(jnp.float32) * jnp.float32(1.0 / (1 << 24))


_OFFSETS = np.array([[dx, dy, dz] for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)], np.int32)


def _feature_d2(points, frequency, seed: int, jitter: float):
    """Squared distances (N,27) float32 from ``points`` (N,3) * frequency to the feature point of
    each of the 27 cells around it (one jittered feature per unit cell, the integer hash above),
    all neighbours at once: the one feature layout ``cellular`` and ``smooth_f1`` share."""
    p = jnp.asarray(points, jnp.float32).reshape(-1, 3) * jnp.float32(frequency)
    cell = jnp.floor(p)
    frac = p - cell
    ci = cell.astype(jnp.int32)[:, None, :] + jnp.asarray(_OFFSETS)[None]      # (N,27,3)
    ix, iy, iz = ci[..., 0], ci[..., 1], ci[..., 2]
    feat = jnp.stack([_u01(_hash_u32(ix, iy, iz, seed + k)) for k in range(3)], -1)
    feat = 0.5 + jnp.float32(jitter) * (feat - 0.5)
    d = jnp.asarray(_OFFSETS, jnp.float32)[None] + feat - frac[:, None, :]
    return jnp.sum(d * d, -1)


@functools.partial(jax.jit, static_argnames=("seed",))
def cellular(points, frequency=1.0, seed: int = 0, jitter: float = 1.0):
    """Worley F1, F2 at ``points`` (N,3): distances to the nearest and second-nearest feature
    point, in units of cells (cell size = 1/frequency). Returns (F1 (N,), F2 (N,)) float32,
    0 <= F1 <= F2; F1 <= sqrt(3) * jitter-ish (always < sqrt(3)); F1 = 0 exactly at a feature.
    """
    d2 = _feature_d2(points, frequency, seed, jitter)
    two = -jax.lax.top_k(-d2, 2)[0]          # the two smallest squared distances, exact
    best1, best2 = two[:, 0], two[:, 1]
    # sqrt guarded so the (unused) derivative at a feature point stays finite
    safe = lambda x: jnp.where(x > 0, jnp.sqrt(jnp.where(x > 0, x, 1.0)), 0.0)  # noqa: E731
    return safe(best1), safe(best2)


def smooth_f1(points, seed: int = 0, k: float = 0.02, jitter: float = 1.0):
    """Smooth Worley F1 at ``points`` (N,3) (cell size 1): the distance to the nearest feature
    point with the hard minimum over the 27 neighbour cells replaced by a smooth minimum of the
    squared distances, ``-k log sum_i exp(-d_i^2 / k)`` (k in cell^2; Quilez, "smooth minimum").
    C-infinity in the position, so a hypertexture built on it passes ``check_grads`` through its
    scale; it differs from ``cellular``'s F1 by at most ~k log(27) / (2 F1) where two features are
    almost equally near, and by < 1e-5 elsewhere. (N,) float32, >= 1e-3. Not jitted: it is traced
    inside the caller's program (crumb.density)."""
    d2 = _feature_d2(points, 1.0, seed, jitter)   # (N, 27)
    m = -jnp.float32(k) * jax.nn.logsumexp(-d2 / jnp.float32(k), axis=1)
    # smooth, NaN-safe sqrt: the smooth minimum may dip a little below 0 between close features
    return jnp.sqrt(jnp.maximum(m, 0.0) + 1e-6)


def cellular_texture(points, amplitude=1.0, frequency=1.0, seed: int = 0, mode: str = "f1"):
    """amplitude * (F1 | F2 | F2 - F1), the 'tiling cellular texture' of the notes. (N,)."""
    f1, f2 = cellular(points, frequency, seed)
    v = {"f1": f1, "f2": f2, "f2-f1": f2 - f1}[mode]
    return jnp.asarray(amplitude, jnp.float32) * v


_GRADS = np.array([[1, 1, 0], [-1, 1, 0], [1, -1, 0], [-1, -1, 0], [1, 0, 1], [-1, 0, 1],
                   [1, 0, -1], [-1, 0, -1], [0, 1, 1], [0, -1, 1], [0, 1, -1], [0, -1, -1],
                   [1, 1, 0], [-1, 1, 0], [0, -1, 1], [0, -1, -1]], np.float32)


@functools.partial(jax.jit, static_argnames=("seed",))
def gradient_noise(points, seed: int = 0):
    """3D gradient noise (Perlin-style, 12 edge gradients, quintic fade). (N,) ~[-1, 1]."""
    p = jnp.asarray(points, jnp.float32).reshape(-1, 3)
    cell = jnp.floor(p)
    f = p - cell
    ci = cell.astype(jnp.int32)
    u = f * f * f * (f * (f * 6 - 15) + 10)
    grads = jnp.asarray(_GRADS)
    out = 0.0
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                h = _hash_u32(ci[:, 0] + dx, ci[:, 1] + dy, ci[:, 2] + dz, seed)
                g = grads[(h & _U32(15)).astype(jnp.int32)]
                d = f - jnp.array([dx, dy, dz], jnp.float32)[None]
                w = ((u[:, 0] if dx else 1 - u[:, 0]) * (u[:, 1] if dy else 1 - u[:, 1])
                     * (u[:, 2] if dz else 1 - u[:, 2]))
                out = out + w * jnp.sum(g * d, 1)
    return out  # |value| <= ~1 (max |g.d| over a cell is < 1.0 for these gradients)


@functools.partial(jax.jit, static_argnames=("octaves", "lacunarity", "gain", "seed"))
def fbm(points, octaves: int = 4, lacunarity: float = 2.0, gain: float = 0.5, amplitude=1.0,
        frequency=1.0, seed: int = 0):
    """Fractal Brownian motion of gradient noise, normalised by the sum of octave weights so
    the result stays in about [-1, 1], times ``amplitude``. (N,) float32."""
    p = jnp.asarray(points, jnp.float32).reshape(-1, 3) * jnp.float32(frequency)
    tot, norm, a, fr = 0.0, 0.0, 1.0, 1.0
    for o in range(int(octaves)):
        # per-octave offset decorrelates the lattice origins
        tot = tot + a * gradient_noise(p * fr + 17.17 * o, seed + 31 * o)
        norm += a
        a *= gain
        fr *= lacunarity
    return jnp.asarray(amplitude, jnp.float32) * tot / norm


def dimple_normals(points, normals, amount, scale, seed: int = 7):
    """Perturb unit normals (N,3) by the tangential gradient of fBm (rotten food's pitted
    surface). amount (N,) or scalar: strength; scale (N,) or scalar: feature size (length).
    Finite-difference gradient (static use). Returns unit (N,3) float32 (numpy)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    s = np.broadcast_to(np.asarray(scale, np.float64), p.shape[:1])[:, None]
    amt = np.broadcast_to(np.asarray(amount, np.float64), p.shape[:1])[:, None]
    q = p / np.maximum(s, 1e-12)
    h = 1e-2
    g = np.zeros_like(p)
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        g[:, k] = (np.asarray(fbm(q + e, seed=seed)) - np.asarray(fbm(q - e, seed=seed))) / (2 * h)
    g -= np.sum(g * n, 1, keepdims=True) * n  # tangential part
    out = n - amt * g
    return (out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)).astype(np.float32)


# ------------------------------------------------------------------ per-object jitter

def jitter_numbers(name: str, seed: int = 0):
    """Two deterministic numbers in [-1, 1] (hue, value) from SHA-256 of ``name``."""
    d = hashlib.sha256(f"{seed}:{name}".encode("utf-8")).digest()
    a = int.from_bytes(d[0:4], "little") / 0xFFFFFFFF
    b = int.from_bytes(d[4:8], "little") / 0xFFFFFFFF
    return np.array([2 * a - 1, 2 * b - 1], np.float32)


# Oklab (Ottosson 2020, "A perceptual color space for image processing"), his published matrices
# for linear sRGB (= Rec.709 primaries, D65): M1 to LMS, cube root, M2 to Lab. They map RGB grey to
# a = b = 0 (a hue jitter leaves greys grey); colour-science's XYZ route (its BT.709 matrix times
# the XYZ M1) differs by ~1e-4 and tints white. The one Oklab of lookdev: jitter (JAX) and the
# variants' colour moves (numpy, float64).
_M1_64 = np.array([[0.4122214708, 0.5363325363, 0.0514459929],
                   [0.2119034982, 0.6806995451, 0.1073969566],
                   [0.0883024619, 0.2817188376, 0.6299787005]])
_M2_64 = np.array([[0.2104542553, 0.7936177850, -0.0040720468],
                   [1.9779984951, -2.4285922050, 0.4505937099],
                   [0.0259040371, 0.7827717662, -0.8086757660]])
_M1, _M2 = _M1_64.astype(np.float32), _M2_64.astype(np.float32)
_M1i, _M2i = np.linalg.inv(_M1_64).astype(np.float32), np.linalg.inv(_M2_64).astype(np.float32)


def rgb_to_oklab(rgb, xp=jnp):
    """Linear Rec.709 (= linear sRGB primaries) (...,3) -> Oklab (...,3) (Ottosson 2020; L = 1
    for RGB white 1.0). xp=jnp: float32, differentiable, negative / zero LMS through a
    sign-preserving, gradient-safe cube root. xp=np: float64 numpy (the variants' colour moves)."""
    if xp is np:
        return np.cbrt(np.asarray(rgb, np.float64) @ _M1_64.T) @ _M2_64.T
    lms = jnp.asarray(rgb, jnp.float32) @ jnp.asarray(_M1).T
    a = jnp.abs(lms)
    cr = jnp.sign(lms) * jnp.where(a > 1e-12, a, 1.0) ** (1.0 / 3.0) * (a > 1e-12)
    return cr @ jnp.asarray(_M2).T


def oklab_to_rgb(lab, xp=jnp):
    """Oklab (...,3) -> linear Rec.709 (...,3), not clipped; xp as in ``rgb_to_oklab``."""
    if xp is np:
        return (np.asarray(lab, np.float64) @ np.linalg.inv(_M2_64).T) ** 3 @ np.linalg.inv(_M1_64).T
    lms_ = jnp.asarray(lab, jnp.float32) @ jnp.asarray(_M2i).T
    return (lms_ ** 3) @ jnp.asarray(_M1i).T


def jitter(name: str, hue_amount, value_amount, color, seed: int = 0):
    """Colour ``color`` (...,3) linear RGB with the per-object jitter of ``name``.

    hue: Oklab (a, b) rotated by 2*pi * hue_amount * h turns-fraction (hue_amount = the
    largest rotation as a fraction of the full circle); value: Oklab L scaled by
    (1 + value_amount * v); (h, v) = jitter_numbers(name) in [-1, 1]. Differentiable in
    hue_amount, value_amount and color. Output clipped to >= 0.
    """
    h, v = (jnp.float32(x) for x in jitter_numbers(name, seed))
    return apply_jitter(color, h, v, hue_amount, value_amount)


def apply_jitter(color, h, v, hue_amount, value_amount):
    """``jitter`` with explicit numbers h, v in [-1, 1] (broadcastable to color[..., 0]).

    Written as ``color + (rgb(jittered lab) - rgb(lab))``: the float32 round trip's error
    cancels, so zero amounts give ``color`` exactly (most presets), and the result is the Oklab
    jitter to float32 precision otherwise."""
    color = jnp.asarray(color, jnp.float32)
    lab = rgb_to_oklab(color)
    ang = 2.0 * jnp.pi * jnp.asarray(hue_amount, jnp.float32) * h
    c, s = jnp.cos(ang), jnp.sin(ang)
    L = lab[..., 0] * (1.0 + jnp.asarray(value_amount, jnp.float32) * v)
    a = c * lab[..., 1] - s * lab[..., 2]
    b = s * lab[..., 1] + c * lab[..., 2]
    return jnp.maximum(color + (oklab_to_rgb(jnp.stack([L, a, b], -1)) - oklab_to_rgb(lab)), 0.0)


def albedo(color, cell, cell_color, noise, noise_color, brown, brown_amount, brown_color, jitter_hv, hue, value):
    """The textured albedo (P,3) of ``shade``: ``color`` (P,3) darkened by the cellular and noise
    fields (P,) in [0,1] times their colour amounts (P,), mixed toward ``brown_color`` (P,3) by
    ``brown_amount * brown`` (P,), then jittered per object (``apply_jitter`` with ``jitter_hv``
    (P,2) = jitter_numbers of each point's object; ``hue``, ``value`` (P,)). ``jitter_hv`` None:
    no jitter (what zero amounts give exactly; static.JITTER says when it is built)."""
    a = color * (1.0 - cell_color[:, None] * cell[:, None])
    a = a * (1.0 - noise_color[:, None] * noise[:, None])
    b = (brown_amount * brown)[:, None]
    a = a * (1.0 - b) + brown_color * b
    if jitter_hv is None:
        return a
    return apply_jitter(a, jitter_hv[:, 0], jitter_hv[:, 1], hue, value)


def used_fields(values: dict) -> tuple[bool, bool, bool]:
    """Which of :func:`food_fields`' (cellular, noise, browning) fields a preset's value map can
    show: one whose amounts are all 0 is not computed (and is 0)."""
    v = values
    return (v["texture.cellular_color"] > 0 or v["texture.cellular_scatter"] > 0,
            v["texture.noise_color"] > 0 or v["texture.noise_scatter"] > 0,
            v["browning.amount"] > 0)


def food_fields(points_obj, values: dict):
    """The static texture fields of a preset at object-space points (N,3): (cellular F1, fBm
    noise, browning pattern), each (N,) float32 in [0, 1]; ``values`` a preset's value map
    (``texture.*_scale``, ``browning.scale``). A field whose amounts are all 0 cannot change
    the picture and is 0 (most presets)."""
    v = values
    zero = np.zeros(len(points_obj), np.float32)
    cell, noise, brown = zero, zero, zero
    use = used_fields(v)
    if use[0]:
        cell = np.clip(np.asarray(cellular(points_obj / v["texture.cellular_scale"])[0], np.float32), 0, 1)
    if use[1]:
        noise = np.clip(np.asarray(fbm(points_obj / v["texture.noise_scale"]), np.float32) * 0.5 + 0.5, 0, 1)
    if use[2]:
        brown = np.asarray(fbm(points_obj / v["browning.scale"] + 17.3), np.float32)
        brown = np.clip((brown * 0.5 + 0.5 - 0.35) / 0.4, 0, 1)
    return cell, noise, brown

"""Uniform-tint subsurface scatter in a voxel grid (course notes, chapter 2 section 3).

The Ratatouille scatter: irradiance sampled over the whole surface of ONE material is
splatted into a voxel grid, blurred with a recursive (IIR) Gaussian and read back at the
shaded points. One scatter length for all three channels (the per-channel lengths of The
Incredibles gave the 'waxy' look); colour comes from a tint before and a tint after the blur.

Meaning of ``distance`` (the preset's ``[scatter] distance``, converted to packet units):
    the standard deviation (sigma) of the isotropic 3D Gaussian kernel, in packet length
    units. Light entering at one point reaches a point ``distance`` away with exp(-1/2) of
    the weight it has at the entry point (per unit area of the receiving surface).
    The splat and the read-back are trilinear (each adds a variance of voxel^2/6 per axis);
    the IIR variance is reduced smoothly by that amount, so the total blur variance is
    ``distance^2 + voxel^2/3 * exp(-3 distance^2 / voxel^2)``, i.e. ``distance^2`` once
    distance is larger than a voxel, and distance -> 0 tends to the trilinear-only result.

Normalisation: scatter = blur(splat(E * pre_tint * area)) / blur(splat(area)) * post_tint,
both read at the shaded points. A uniformly lit material therefore keeps its level exactly,
whatever its shape, the distance or the grid boundary (both blurs lose the same weight).

Grids are per material: call ``prepare`` and ``scatter_term`` once per material slot with
that material's samples. Several materials share a grid (the 'rotten garbage pile' bleed of
the notes) only when the caller concatenates their samples into one call.

IIR filter: the Young & van Vliet (1995) recursive Gaussian scheme (causal recursion
forward, the same recursion backward, per axis; ``jax.lax.scan`` along the axis with the
other two axes and the channels vectorised), with the 4th-order pole set of van Vliet,
Young & Verbeek (1998) because the 1995 3rd-order coefficients deviate 4-9 % from a
Gaussian at the peak (measured) and would break radial symmetry. The pole scale q is solved
(Newton, implicit-function gradient) so that the discrete impulse response's variance is
exactly sigma^2: smooth in sigma, which is a fitted parameter. Below sigma ~0.7 voxel the
pass is blended smoothly toward the identity with the variance kept exact, so distance -> 0
works and gradients stay finite. Boundaries: the signal is zero outside the grid (there is
no material there); the forward pass starts from a zero state (exact) and the backward pass
from the Triggs & Sdika (2006) initial state for a zero continuation, computed by solving
the K x K Stein equation M = G M F + B e1 e1^T F. The result equals the infinite-domain
filter of the zero-extended grid, restricted to the grid. Because of that, each axis's
operator is the Toeplitz matrix of the 1D impulse response; ``iir_gaussian`` by default
builds it from the response's taps (``kernel_taps``: the partial-fraction closed form, read
from a float64 table of it for axes up to 72 voxels) and applies it as three small matrix
products (about 4x faster forward + backward than scanning the grid on a 2-core CPU, same
numbers to float32 rounding; method="scan" runs the recursion over the grid itself).
"""
from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from ..io.errors import LookdevError

# Variance added by one trilinear splat + one trilinear read-back, in voxel^2 (per axis).
_TRILINEAR_VAR = 1.0 / 3.0


@dataclasses.dataclass(frozen=True)
class GridLayout:
    """Static voxel grid: ``origin`` (3,) world position of voxel (0,0,0)'s centre,
    ``voxel`` edge length (packet units), ``shape`` (nx, ny, nz) python ints.
    Hashable; registered as a pytree with no leaves, so it can sit in a jitted static pytree.
    """

    origin: tuple
    voxel: float
    shape: tuple

    @property
    def size(self) -> int:
        nx, ny, nz = self.shape
        return nx * ny * nz


jax.tree_util.register_static(GridLayout)


def layout_for(points, max_distance, resolution: int = 64, margin_sigmas: float = 3.0,
               max_margin_fraction: float = 1.0) -> GridLayout:
    """Grid around ``points`` (N,3) plus a margin of ``margin_sigmas * max_distance`` per side.

    ``max_distance``: the largest scatter distance (sigma, packet units) this grid will be
    used with (a fit's upper bound). ``resolution``: voxels along the longest axis.
    The margin is capped at ``max_margin_fraction`` times the material's largest extent so a
    huge distance does not spend the whole grid on empty space (the normalised blur does not
    lose level at a boundary, so a short margin only changes the result near the grid edge).
    """
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    if pts.shape[0] == 0 or not np.all(np.isfinite(pts)):
        raise LookdevError("scatter grid needs at least one finite point", key="scatter")
    if resolution < 4:
        raise LookdevError(f"grid resolution must be >= 4, got {resolution}", key="scatter")
    lo, hi = pts.min(0), pts.max(0)
    ext = float(np.max(hi - lo))
    margin = margin_sigmas * max(float(max_distance), 0.0)
    margin = min(margin, max_margin_fraction * ext) if ext > 0 else margin
    margin = max(margin, 1e-6 * max(ext, 1.0))
    lo = lo - margin
    hi = hi + margin
    full = float(np.max(hi - lo))
    voxel = full / (resolution - 1)
    # +1 voxel of slack on each side so every point has all 8 trilinear neighbours inside.
    shape = tuple(int(math.ceil((hi[i] - lo[i]) / voxel)) + 3 for i in range(3))
    origin = tuple(float(lo[i] - voxel) for i in range(3))
    return GridLayout(origin=origin, voxel=float(voxel), shape=shape)


def splat_weights(layout: GridLayout, points):
    """Trilinear stencil of ``points`` (N,3) in ``layout``.

    Returns idx (N,8) int32 flat voxel indices (x-major: i*ny*nz + j*nz + k) and
    w (N,8) float32 weights summing to 1 (0 for points outside the grid). numpy, static.
    """
    pts = np.asarray(points, np.float64).reshape(-1, 3)
    shape = np.array(layout.shape)
    f = (pts - np.array(layout.origin)) / layout.voxel
    base = np.floor(f).astype(np.int64)
    inside = np.all((base >= 0) & (base <= shape - 2), axis=1) & np.all(np.isfinite(pts), 1)
    base = np.clip(base, 0, shape - 2)
    t = np.clip(f - base, 0.0, 1.0)
    idx = np.zeros((pts.shape[0], 8), np.int64)
    w = np.zeros((pts.shape[0], 8), np.float64)
    ny, nz = layout.shape[1], layout.shape[2]
    c = 0
    for dx in (0, 1):
        for dy in (0, 1):
            for dz in (0, 1):
                ii = base + np.array([dx, dy, dz])
                idx[:, c] = ii[:, 0] * ny * nz + ii[:, 1] * nz + ii[:, 2]
                wx = t[:, 0] if dx else 1 - t[:, 0]
                wy = t[:, 1] if dy else 1 - t[:, 1]
                wz = t[:, 2] if dz else 1 - t[:, 2]
                w[:, c] = wx * wy * wz
                c += 1
    w[~inside] = 0.0
    return idx.astype(np.int32), w.astype(np.float32)


def splat(layout: GridLayout, idx, w, values, weights=None):
    """Scatter-add ``values`` (N,C) times ``weights`` (N,) into a grid (nx,ny,nz,C) float32.

    Differentiable in values and weights.
    """
    values = jnp.asarray(values, jnp.float32)
    if weights is not None:
        values = values * jnp.asarray(weights, jnp.float32)[:, None]
    contrib = jnp.asarray(w, jnp.float32)[:, :, None] * values[:, None, :]  # (N,8,C)
    C = values.shape[-1]
    flat = jnp.zeros((layout.size, C), jnp.float32)
    flat = flat.at[jnp.asarray(idx).reshape(-1)].add(contrib.reshape(-1, C))
    return flat.reshape(tuple(layout.shape) + (C,))


def sample(layout: GridLayout, grid, points=None, idx=None, w=None):
    """Trilinear read of ``grid`` (nx,ny,nz,C) at ``points`` (N,3) or a precomputed (idx, w).

    Returns (N,C) float32 (0 outside the grid). Differentiable in grid.
    """
    if idx is None:
        idx, w = splat_weights(layout, points)
    C = grid.shape[-1]
    flat = grid.reshape(-1, C)
    g = flat[jnp.asarray(idx)]  # (N,8,C)
    return jnp.sum(g * jnp.asarray(w, jnp.float32)[:, :, None], axis=1)


# --------------------------------------------------------------------------- IIR Gaussian

# Normalised z-domain poles (design sigma0 = 2) of the 4th-order recursive Gaussian of
# van Vliet, Young & Verbeek (1998), the L-infinity-optimised successor of the Young & van
# Vliet (1995) 3rd-order filter. Measured peak-relative L-inf error vs a sampled Gaussian:
# 1995 3rd order 4-9 %, these 4th-order poles 0.3-0.5 % for sigma >= 2 (2 % at sigma = 1).
_POLES = np.array([1.13228 + 1.28114j, 1.13228 - 1.28114j,
                   1.78534 + 0.46763j, 1.78534 - 0.46763j])
_LOG_POLES = np.log(_POLES)
_ORDER = len(_POLES)
# Below this per-axis variance (voxel^2) the filter is blended toward the identity.
_MIN_FILTER_VAR = 0.5
_NEWTON_STEPS = 12


def _pole_scale_variance(log_q):
    """Variance (voxel^2) of the forward+backward cascade with poles d^(-1/q), q = exp(log_q):
    sum_i 2 p_i / (1 - p_i)^2 (exact for the infinite impulse response)."""
    p = jnp.exp(-jnp.asarray(_LOG_POLES, jnp.complex64) * jnp.exp(-log_q))
    return jnp.real(jnp.sum(2.0 * p / (1.0 - p) ** 2))


def _solve_log_q(var):
    """log q with variance(q) == var (var >= _MIN_FILTER_VAR). Newton in log-log space,
    iterated without gradient, then one differentiable step (implicit-function gradient)."""
    logv = lambda u: jnp.log(_pole_scale_variance(u))
    dlogv = jax.grad(logv)
    vs = jax.lax.stop_gradient(var)
    # Start from a linear fit of q(sigma); the variance is monotone in q only for q >~ 0.4.
    u0 = jnp.clip(jnp.log(0.455 * jnp.sqrt(vs) + 0.09), math.log(0.45), 8.0)  # the range body() keeps

    def body(_, u):
        return jnp.clip(u - (logv(u) - jnp.log(vs)) / dlogv(u), math.log(0.45), 8.0)

    u = jax.lax.stop_gradient(jax.lax.fori_loop(0, _NEWTON_STEPS, body, u0))
    return u - (logv(u) - jnp.log(var)) / jax.lax.stop_gradient(dlogv(u))


def _filter_variance(var):
    """(var_f, t): the filter's own variance, a smooth max(var, _MIN_FILTER_VAR), and the identity
    blend t = var / var_f that keeps the pass's variance exactly ``var`` (voxel^2, >= 0)."""
    var = jnp.maximum(var, 0.0)
    # smooth max(var, MIN) = (var^8 + MIN^8)^(1/8), written so that a huge var (a scatter
    # distance far beyond the grid) does not overflow float32 (inf value, NaN gradient)
    hi = jnp.maximum(var, _MIN_FILTER_VAR)
    lo = jnp.minimum(var, _MIN_FILTER_VAR)
    var_f = hi * (1.0 + (lo / hi) ** 8) ** 0.125
    return var_f, var / var_f


def _filter_poles(var):
    """(1/q, t): the recursion's poles are p_i = d_i^(-1/q), i.e. -log p_i = _LOG_POLES_i / q; t
    the identity blend; for per-axis variance ``var`` (voxel^2). See :func:`_coefficients`."""
    var_f, t = _filter_variance(var)
    return jnp.exp(-_solve_log_q(var_f)), t


@jax.jit
def _coefficients(var):
    """Recursion coefficients for per-axis variance ``var`` (voxel^2).

    Returns (B, a (K,), t): w[n] = B x[n] + sum_k a[k] w[n-1-k]; the pass output is blended
    x + t (filtered - x), t in [0, 1], so the variance stays exactly ``var`` while the filter
    itself never goes below _MIN_FILTER_VAR (where the recursive shape degrades and the pole
    scale is ill-conditioned). C-infinity in var; var = 0 is the exact identity.
    """
    inv_q, t = _filter_poles(var)
    p = jnp.exp(-jnp.asarray(_LOG_POLES, jnp.complex64) * inv_q.astype(jnp.complex64))
    poly = jnp.ones((1,), jnp.complex64)
    for i in range(_ORDER):  # prod (1 - p_i z^-1)
        poly = jnp.concatenate([poly, jnp.zeros((1,), jnp.complex64)]) - \
            p[i] * jnp.concatenate([jnp.zeros((1,), jnp.complex64), poly])
    poly = jnp.real(poly)
    a = -poly[1:]
    B = jnp.sum(poly)  # unit DC gain
    return B, a, t


def _backward_init_matrix(B, a):
    """Triggs-Sdika K x K matrix M: backward initial state (y[N], ..., y[N+K-1]) =
    M @ (w[N-1], ..., w[N-K]) for a signal that is zero beyond the end. Solves the Stein
    equation M = G M F + B e1 e1^T F with F = G = the companion matrix of the recursion."""
    K = a.shape[0]
    F = jnp.concatenate([a[None, :], jnp.eye(K - 1, K, dtype=jnp.float32)], axis=0)
    E = jnp.zeros((K, K), jnp.float32).at[0, 0].set(1.0)
    Cm = B * E @ F
    # Column-major vec: vec(G M F) = (F^T kron G) vec(M).
    Ksys = jnp.eye(K * K, dtype=jnp.float32) - jnp.kron(F.T, F)
    vecM = jnp.linalg.solve(Ksys, Cm.T.reshape(-1))
    return vecM.reshape(K, K).T


def _filter_axis0(x, B, a, t, M):
    """Forward + backward recursive pass along axis 0 of x (L, ...), blended by t."""
    L = x.shape[0]
    K = a.shape[0]
    z = jnp.zeros(x.shape[1:], x.dtype)

    def step(carry, xn):
        wn = B * xn + sum(a[k] * carry[k] for k in range(K))
        return (wn,) + carry[:-1], wn

    _, w = jax.lax.scan(step, (z,) * K, x)
    tail = jnp.stack([w[L - 1 - k] for k in range(K)])   # (K, ...)
    init = jnp.tensordot(M, tail, axes=1)                 # y[L], ..., y[L+K-1]
    _, y = jax.lax.scan(step, tuple(init[k] for k in range(K)), w, reverse=True)
    return x + t * (y - x)


def kernel_taps(length: int, var_vox):
    """h[k], k = 0..length-1: the infinite-domain impulse response of the forward + backward
    recursion (and identity blend) at offset k. (length,) float32; differentiable in ``var_vox``.

    Axes up to ``_TABLE_LEN`` voxels (every grid of the built-in qualities) read the taps from a
    table of the closed form below, computed once in float64 (:func:`_table_taps`); longer axes
    evaluate the closed form (:func:`closed_form_taps`). Both stay within 2e-7 of the recursion
    run in float64 (``tests/test_scatter.py``)."""
    if length <= _TABLE_LEN:
        return _table_taps(length, var_vox)
    return closed_form_taps(length, var_vox)


def closed_form_taps(length: int, var_vox):
    """:func:`kernel_taps` for any ``length``, evaluated in float32 (the table's source, in float64).

    In closed form, by partial fractions of the cascade's transfer function
    B^2 / (D(z) D(1/z)), D(z) = prod_i (1 - p_i z^-1), B = D(1) (the residues at its poles
    inside the unit circle; e.g. Oppenheim & Schafer, *Discrete-Time Signal Processing*, 3rd
    ed., sec. 3.3):

        h_f[k] = sum_i c_i p_i^|k|,  c_i = B^2 / (prod_{j != i} (1 - p_j / p_i) prod_j (1 - p_i p_j)),

    each ``1 - exp(-w)`` written ``w phi(w)``, ``phi`` by ``expm1``, so the powers of 1/q cancel
    (:func:`_tap_scale`) and poles near 1 (long blurs) keep their precision. Running the recursion
    over an impulse in float32 (the ``scan`` method of :func:`iir_gaussian_var`) gives the same
    taps to ~1e-7 up to sigma ~5 voxels, but loses them beyond sigma ~10 (variance 500: the taps
    keep half their mass; 2,000: none); these stay within 1e-7 of float64 up to variance 1e6
    (``tests/test_scatter.py``). Two scans and a 16 x 16 solve fewer: ~100 fewer kernels in a
    fit's step program (its compile time unchanged within this machine's noise)."""
    inv_q, t = _filter_poles(jnp.asarray(var_vox, jnp.float32))
    lp = jnp.asarray(_LOG_POLES, jnp.complex64) * inv_q.astype(jnp.complex64)   # -log p_i
    phi = lambda w: -jnp.expm1(-w) / w   # noqa: E731  (1 - e^-w) / w, ~1 for a small w
    num = jnp.prod(phi(lp)) ** 2
    coef = []
    for n, i in enumerate(range(0, _ORDER, 2)):   # the poles come in conjugate pairs: h_f = sum 2 Re(c_i p_i^k)
        w = jnp.stack([lp[j] - lp[i] for j in range(_ORDER) if j != i] + [lp[i] + lp[j] for j in range(_ORDER)])
        c = inv_q * _TAP_SCALE[n] * num / jnp.prod(phi(w))
        coef += [jnp.real(lp[i]), jnp.imag(lp[i]), jnp.real(c), jnp.imag(c)]
    # a handful of scalars, materialised: left to fusion, XLA recomputes them (complex expm1s) in
    # every entry of the blur's per-voxel and per-point consumers
    coef = jax.lax.optimization_barrier(jnp.stack(coef + [t]))
    k = jnp.arange(max(length, _ORDER), dtype=jnp.float32)
    h = jnp.zeros(k.shape, jnp.float32)
    for i in range(_ORDER // 2):   # Re(c p^k) = e^(-k a) (Re c cos(k b) + Im c sin(k b)), p = e^-(a + ib)
        a, b, cr, ci = coef[4 * i], coef[4 * i + 1], coef[4 * i + 2], coef[4 * i + 3]
        h = h + 2.0 * jnp.exp(-k * a) * (cr * jnp.cos(k * b) + ci * jnp.sin(k * b))
    delta = (k == 0).astype(jnp.float32)
    return jax.lax.optimization_barrier((delta + coef[-1] * (h - delta))[:length])


def _tap_scale():
    """c_i q / (the phi factors) of :func:`kernel_taps`, per conjugate pair: with every factor
    1 - e^-w written w phi(w), w = L / q for the constant L of _LOG_POLES, the powers of 1/q
    cancel to one (B^2 ~ q^-8, the denominator ~ q^-7), so long blurs (q large) neither
    underflow float32 nor lose precision: (prod_i L_i)^2 / (prod_{j != i} (L_j - L_i) prod_j (L_i + L_j))."""
    L = _LOG_POLES.astype(np.complex128)
    out = [np.prod(L) ** 2 / (np.prod([L[j] - L[i] for j in range(_ORDER) if j != i]) * np.prod(L[i] + L))
           for i in range(0, _ORDER, 2)]
    return np.asarray(out, np.complex64)


_TAP_SCALE = _tap_scale()


# The taps as a table (issue 14). In a fit's step program the closed form above (the pole scale's
# Newton solve, the complex partial fractions and their derivative, for every blur) compiled to
# about a quarter of the program's XLA time; a table read and a cubic compile to a few kernels.
# The table holds the filter's taps h(v) and dh/dz at _TABLE_N values of z = log v, v >=
# _MIN_FILTER_VAR the filter's own variance (the smooth max of _filter_variance; the identity
# blend t is applied after the read, as in the closed form). Cubic Hermite interpolation in z is then
# within float32 rounding of the float64 recursion (measured over 400 variances from 0 to 1e6:
# at most 1.2e-7, median 2e-8; 128 nodes gave 1.4e-7). Above _TABLE_VMAX (sigma 1,000 voxels,
# flat across any grid) the taps are those of _TABLE_VMAX.
_TABLE_LEN = 72      # the default grids' longest axis is 64 + 3 voxels
_TABLE_N = 192
_TABLE_VMAX = 1e6


def _filter_taps_f64(var_f: np.ndarray, length: int) -> np.ndarray:
    """The closed form's filter taps (no identity blend) in float64: (len(var_f), length) for
    filter variances var_f >= _MIN_FILTER_VAR (voxel^2). log q by Newton on the variance written
    as sum_i 1 / (2 sinh^2(x_i / 2)), x_i = -log p_i (the closed form of _pole_scale_variance
    without the cancellation of 1 - p near 1), then h[k] = sum_i c_i p_i^k (kernel_taps)."""
    var_f = np.asarray(var_f, np.float64)
    lp0 = _LOG_POLES.astype(np.complex128)

    def log_var(u):
        x = lp0[None, :] * np.exp(-u)[:, None]
        return np.log(np.real(np.sum(0.5 / np.sinh(0.5 * x) ** 2, axis=1)))

    u = np.log(0.455 * np.sqrt(var_f) + 0.09)
    for _ in range(50):
        g = log_var(u) - np.log(var_f)
        u = u - g / ((log_var(u + 1e-7) - log_var(u - 1e-7)) / 2e-7)
    if not np.all(np.abs(log_var(u) - np.log(var_f)) < 1e-12):
        raise AssertionError("scatter taps table: the pole scale did not converge")
    p = np.exp(-lp0[None, :] * np.exp(-u)[:, None])      # (N, 4)
    B2 = np.prod(1.0 - p, axis=1) ** 2
    k = np.arange(length)
    h = np.zeros((len(var_f), length))
    for i in range(0, _ORDER, 2):   # conjugate pairs: 2 Re(c_i p_i^k)
        den = np.prod([1.0 - p[:, j] / p[:, i] for j in range(_ORDER) if j != i], axis=0) * \
            np.prod([1.0 - p[:, i] * p[:, j] for j in range(_ORDER)], axis=0)
        h += 2.0 * np.real((B2 / den)[:, None] * p[:, i:i + 1] ** k[None, :])
    return h


def _build_tap_table():
    z = np.linspace(math.log(_MIN_FILTER_VAR), math.log(_TABLE_VMAX), _TABLE_N)
    e = 1e-5   # central differences in z, in float64: truncation ~1e-11, far below float32
    h = _filter_taps_f64(np.exp(z), _TABLE_LEN)
    dh = (_filter_taps_f64(np.exp(z + e), _TABLE_LEN) - _filter_taps_f64(np.exp(z - e), _TABLE_LEN)) / (2 * e)
    return float(z[0]), float(z[1] - z[0]), h.astype(np.float32), (dh * (z[1] - z[0])).astype(np.float32)


_TABLE_Z0, _TABLE_DZ, _TABLE_H, _TABLE_DH = _build_tap_table()   # 55 KB each; ~30 ms at import


def _table_taps(length: int, var_vox):
    """:func:`kernel_taps` from the table (length <= _TABLE_LEN): the same smooth max and identity
    blend as the closed form (_filter_variance), the filter's taps by cubic Hermite interpolation in z."""
    var_f, t = _filter_variance(jnp.asarray(var_vox, jnp.float32))
    x = jnp.clip((jnp.log(var_f) - _TABLE_Z0) / _TABLE_DZ, 0.0, _TABLE_N - 1.0)
    i = jnp.clip(jnp.floor(x), 0.0, _TABLE_N - 2.0)
    f = x - i
    i = i.astype(jnp.int32)
    H, D = jnp.asarray(_TABLE_H[:, :length]), jnp.asarray(_TABLE_DH[:, :length])
    f2 = f * f
    f3 = f2 * f
    h = ((2.0 * f3 - 3.0 * f2 + 1.0) * H[i] + (f3 - 2.0 * f2 + f) * D[i] +
         (3.0 * f2 - 2.0 * f3) * H[i + 1] + (f3 - f2) * D[i + 1])
    delta = (jnp.arange(length) == 0).astype(jnp.float32)
    return delta + t * (h - delta)


@functools.partial(jax.jit, static_argnums=0)
def axis_operator(length: int, var_vox):
    """The 1D recursive filter (forward + backward, zero outside the axis) as a dense (L, L)
    matrix A[i, j] = h[|i - j|]. Because the boundaries are the exact zero continuation, the
    operator is the restriction of the infinite symmetric kernel: Toeplitz and symmetric,
    and equal to what the scan over the grid computes."""
    h = kernel_taps(length, var_vox)
    i = np.arange(length)
    return h[np.abs(i[:, None] - i[None, :])]


def _blur_matrix_impl(grid, var_vox):
    nx, ny, nz = grid.shape[:3]
    A = axis_operator(max(nx, ny, nz), var_vox)  # shorter axes use its top-left block
    Ax, Ay, Az = A[:nx, :nx], A[:ny, :ny], A[:nz, :nz]
    g = jnp.einsum("ai,ijkc->ajkc", Ax, grid)
    g = jnp.einsum("bj,ajkc->abkc", Ay, g)
    return jnp.einsum("ck,abkd->abcd", Az, g)


_blur_matrix = jax.custom_jvp(_blur_matrix_impl)


def _blur_matrix_jvp(primals, tangents):
    """The blur's JVP: linear in the grid's tangent, and for the variance the derivative grid
    d blur / d var (one pass at the primal point) times its tangent. Under a batch of tangents
    (the fit's forward-mode Jacobian) that grid is computed once per batch, not once per
    tangent: the same numbers as differentiating through the three products (symbolic zero
    tangents skip their part)."""
    grid, var = primals
    g_dot, v_dot = tangents
    t = None
    if isinstance(v_dot, jax.custom_derivatives.SymbolicZero):
        out = _blur_matrix_impl(grid, var)
    else:
        out, d_var = jax.jvp(lambda v: _blur_matrix_impl(grid, v), (var,), (jnp.ones_like(var),))
        t = d_var * v_dot
    if not isinstance(g_dot, jax.custom_derivatives.SymbolicZero):
        tg = _blur_matrix_impl(g_dot, var)
        t = tg if t is None else t + tg
    return out, jnp.zeros_like(out) if t is None else t


_blur_matrix.defjvp(_blur_matrix_jvp, symbolic_zeros=True)


@functools.partial(jax.jit, static_argnames=("method",))
def iir_gaussian_var(grid, var_vox, method: str = "matrix"):
    """Recursive Gaussian of variance ``var_vox`` (voxel^2, scalar, may be traced) along the
    three spatial axes of ``grid`` (nx,ny,nz,C). Zero outside the grid. Differentiable in
    var_vox and grid; exact identity at var_vox = 0.

    method "scan": the recursion runs over the grid (lax.scan along each axis, the other axes
    and channels vectorised). method "matrix" (default): the recursion builds each axis's
    (L, L) operator and the grid is multiplied by it; the same numbers, but on a 2-core CPU
    about 4x faster forward + backward at 64^3 (scan-loop overhead dominates there).
    """
    grid = jnp.asarray(grid, jnp.float32)
    if min(grid.shape[:3]) < _ORDER:
        raise LookdevError(f"IIR grid axes must be >= {_ORDER} voxels, got {grid.shape[:3]}",
                           key="scatter")
    var_vox = jnp.asarray(var_vox, jnp.float32)
    if method == "matrix":
        return _blur_matrix(grid, var_vox)
    if method != "scan":
        raise LookdevError(f"unknown IIR method {method!r}", key="scatter")
    B, a, t = _coefficients(var_vox)
    M = _backward_init_matrix(B, a)
    out = grid
    for ax in range(3):
        moved = jnp.moveaxis(out, ax, 0)
        moved = _filter_axis0(moved, B, a, t, M)
        out = jnp.moveaxis(moved, 0, ax)
    return out


def iir_gaussian(grid, sigma_vox, method: str = "matrix"):
    """Recursive Gaussian blur with standard deviation ``sigma_vox`` voxels.

    grid: (nx,ny,nz,C) float32; sigma_vox: scalar (may be traced and differentiated).
    The impulse response's variance is exactly sigma_vox^2 on every axis for all sigma
    (infinite domain); the shape matches a sampled Gaussian to ~0.5 % of the peak for
    sigma >= 2 and ~2 % at sigma = 1; below sigma ~0.5 it blends smoothly to the identity
    (finite gradients at sigma = 0; the blend starts below sigma ~0.85).
    """
    s = jnp.asarray(sigma_vox, jnp.float32)
    return iir_gaussian_var(grid, s * s, method)


def _iir_variance_for(distance, voxel):
    """IIR variance (voxel^2) for a scatter ``distance`` (sigma, length units): removes the
    trilinear splat + read-back variance smoothly (see module docstring)."""
    v = (jnp.asarray(distance, jnp.float32) / voxel) ** 2
    c = _TRILINEAR_VAR
    return v - c * (1.0 - jnp.exp(-v / c))


# --------------------------------------------------------------------------- scatter term

@dataclasses.dataclass(frozen=True)
class ScatterGeometry:
    """Static per-material scatter geometry (a pytree: layout static, arrays leaves).

    idx_surface (N,8) i32, w_surface (N,8) f32: whole-surface samples' stencils;
    area (N,) f32: area each surface sample stands for (normalised to mean 1 here, the blur
    is normalised so only relative areas matter); idx_pix (P,8), w_pix (P,8): shaded points.
    """

    layout: GridLayout
    idx_surface: object
    w_surface: object
    area: object
    idx_pix: object
    w_pix: object


jax.tree_util.register_dataclass(
    ScatterGeometry,
    data_fields=["idx_surface", "w_surface", "area", "idx_pix", "w_pix"],
    meta_fields=["layout"])


def prepare(surface_points, area, pixel_points, max_distance, resolution: int = 64,
            margin_sigmas: float = 3.0) -> ScatterGeometry:
    """Build the static scatter geometry for ONE material (its own grid).

    surface_points (N,3): whole-surface samples (displaced positions, per the notes);
    area (N,): their areas; pixel_points (P,3): the shaded points of that material;
    max_distance: largest scatter distance the grid is used with (packet units).
    To share one grid between materials, concatenate their samples before calling.
    """
    surface_points = np.asarray(surface_points, np.float32).reshape(-1, 3)
    area = np.asarray(area, np.float64).reshape(-1)
    if area.shape[0] != surface_points.shape[0]:
        raise LookdevError("area must have one value per surface sample", key="scatter")
    layout = layout_for(surface_points, max_distance, resolution, margin_sigmas)
    idx_s, w_s = splat_weights(layout, surface_points)
    idx_p, w_p = splat_weights(layout, pixel_points)
    mean = area.mean() if area.size and area.mean() > 0 else 1.0
    from ..geometry.raster import to_device   # not jnp.asarray: no per-shape XLA program

    return ScatterGeometry(layout, to_device(idx_s), to_device(w_s), to_device(area / mean, np.float32),
                           to_device(idx_p), to_device(w_p))


def blurred_grid(layout: GridLayout, idx_surface, w_surface, irradiance, area, distance, pre_tint):
    """The blurred (nx,ny,nz,4) float32 grid of ``scatter_term``: channels 0-2 the splatted
    E * pre_tint * area, channel 3 the splatted area (occupancy), both through the same IIR
    Gaussian (arguments as in ``scatter_term``)."""
    E = jnp.asarray(irradiance, jnp.float32) * jnp.asarray(pre_tint, jnp.float32)
    area = jnp.asarray(area, jnp.float32)
    # Scale-free: only relative area matters, so normalise to keep eps meaningful.
    area = area / jnp.maximum(jnp.mean(area), 1e-30)
    vals = jnp.concatenate([E, jnp.ones_like(E[:, :1])], axis=1)  # numerator + occupancy
    grid = splat(layout, idx_surface, w_surface, vals, area)
    var = _iir_variance_for(distance, layout.voxel)
    return iir_gaussian_var(grid, var)


def read_normalised(layout: GridLayout, grid, idx, w, post_tint):
    """Normalised read of a ``blurred_grid`` at the stencils (idx (N,8), w (N,8)): num / occupancy
    * post_tint, (N,3) float32, 0 where a point has no surface weight nearby."""
    s = sample(layout, grid, idx=idx, w=w)
    num, den = s[:, :3], s[:, 3:]
    ok = den > 1e-6
    out = jnp.where(ok, num / jnp.where(ok, den, 1.0), 0.0)
    return out * jnp.asarray(post_tint, jnp.float32)


@functools.partial(jax.jit, static_argnums=0)
def scatter_term(layout: GridLayout, idx_surface, w_surface, irradiance, area, idx_pix,
                 w_pix, distance, pre_tint, post_tint):
    """Normalised uniform-tint scatter at the shaded points.

    layout: GridLayout of this material; idx_surface (N,8) i32, w_surface (N,8) f32;
    irradiance (N,3) f32 RGB at the surface samples, already summed over lights with their
    per-light scatter weights; area (N,) f32; idx_pix (P,8), w_pix (P,8);
    distance: scalar, Gaussian sigma in packet units (see module docstring);
    pre_tint, post_tint: (3,) RGB.
    Returns (P,3) float32: sample(blur(splat(E*pre*area))) / sample(blur(splat(area))) * post.
    0 where a shaded point has no surface weight nearby. Differentiable in irradiance,
    distance and the tints.
    """
    grid = blurred_grid(layout, idx_surface, w_surface, irradiance, area, distance, pre_tint)
    return read_normalised(layout, grid, idx_pix, w_pix, post_tint)


def scatter(geom: ScatterGeometry, irradiance, distance, pre_tint, post_tint):
    """``scatter_term`` with a prepared ScatterGeometry. Returns (P,3)."""
    return scatter_term(geom.layout, geom.idx_surface, geom.w_surface, irradiance, geom.area,
                        geom.idx_pix, geom.w_pix, distance, pre_tint, post_tint)


@functools.partial(jax.jit, static_argnums=0)
def _scatter_and_read(layout, idx_surface, w_surface, irradiance, area, idx_pix, w_pix, idx_x, w_x, distance,
                      pre_tint, post_tint):
    grid = blurred_grid(layout, idx_surface, w_surface, irradiance, area, distance, pre_tint)
    return read_normalised(layout, grid, idx_pix, w_pix, post_tint), read_normalised(layout, grid, idx_x, w_x, post_tint)


def scatter_and_read(geom: ScatterGeometry, irradiance, distance, pre_tint, post_tint, idx_x, w_x):
    """``scatter`` at the shaded points and, from the same blurred grid, at extra stencils
    (idx_x (M,8), w_x (M,8); the crumb's march points inside the material). ((P,3), (M,3))."""
    return _scatter_and_read(geom.layout, geom.idx_surface, geom.w_surface, irradiance, geom.area, geom.idx_pix,
                             geom.w_pix, idx_x, w_x, distance, pre_tint, post_tint)


def softened_diffuse(albedo, e_direct, e_soft, softening, fleck):
    """Diffuse with softening (chapter 2 section 3): ``albedo / pi * mix(E, E_soft, softening * (1 - fleck))``.

    albedo, e_direct, e_soft (P,3); softening, fleck (P,) (flecks stay sharp) -> (P,3) float32.
    """
    mix = (softening * (1.0 - fleck))[:, None]
    return albedo * (1.0 / math.pi) * (e_direct * (1.0 - mix) + e_soft * mix)


def scatter_radiance(amount, blurred):
    """Scatter as radiance: ``amount * blurred / pi``; amount (P,), blurred (P,3) from ``scatter``."""
    return amount[:, None] * blurred * (1.0 / math.pi)

"""Tests for lookdev.scatter: IIR Gaussian accuracy, boundaries, symmetry, normalised scatter."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads
from scipy.signal import lfilter

from lookdev.shading import scatter as S
from lookdev.io.errors import LookdevError


def fibonacci_sphere(n, radius=1.0, centre=(0.0, 0.0, 0.0)):
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    phi = np.pi * (1 + 5 ** 0.5) * i
    nrm = np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)
    return (np.asarray(centre) + radius * nrm).astype(np.float32), nrm.astype(np.float32)


def impulse_grid(n, at, C=1):
    g = np.zeros((n, n, n, C), np.float32)
    g[at] = 1.0
    return jnp.asarray(g)


# ------------------------------------------------------------------ the 1D recursion

@pytest.mark.parametrize("sigma", [0.3, 1.0, 3.0, 8.0])
def test_recursion_unit_gain_and_exact_variance(sigma):
    # Independent check with scipy's lfilter on a long line: sum 1, variance sigma^2.
    B, a, t = (np.asarray(v, np.float64) for v in S._coefficients(jnp.float32(sigma ** 2)))
    L = 1200
    x = np.zeros(2 * L + 1)
    x[L] = 1
    den = np.concatenate([[1.0], -a])
    y = lfilter([B], den, lfilter([B], den, x)[::-1])[::-1]
    y = x + t * (y - x)
    k = np.arange(-L, L + 1)
    assert abs(y.sum() - 1) < 1e-5
    assert abs(np.sum(y * k * k) - sigma ** 2) < 2e-3 * sigma ** 2 + 1e-5


def _recursion_taps_f64(var, n):
    """The first ``n`` taps of the forward + backward recursion (and identity blend) of per-axis
    variance ``var``, all in float64 and independent of lookdev's solve: the pole scale q by
    brentq on the cascade's variance sum 2 p / (1 - p)^2, the impulse response by scipy's lfilter
    on a long line."""
    import math

    from scipy.optimize import brentq

    hi, lo = max(var, S._MIN_FILTER_VAR), min(var, S._MIN_FILTER_VAR)
    var_f = hi * (1 + (lo / hi) ** 8) ** 0.125
    lp = S._LOG_POLES.astype(np.complex128)

    def variance(log_q):
        x = lp * math.exp(-log_q)
        return float(np.real(np.sum(0.5 / np.sinh(0.5 * x) ** 2)))   # = sum 2 p / (1 - p)^2, p = e^-x

    log_q = brentq(lambda u: math.log(variance(u)) - math.log(var_f), math.log(0.45), 12.0, xtol=1e-15)
    poly = np.real(np.poly(np.exp(-lp * math.exp(-log_q))))
    L = 4000
    x = np.zeros(2 * L + 1)
    x[L] = 1
    y = lfilter([poly.sum()], poly, lfilter([poly.sum()], poly, x)[::-1])[::-1]
    y = x + (var / var_f) * (y - x)
    return y[L:L + n], y


@pytest.mark.parametrize("length", [200, 64])   # 200: the closed form; 64: the table (S._TABLE_LEN)
@pytest.mark.parametrize("sigma", [0.0, 0.3, 0.7, 1.0, 3.0, 8.0, 20.0, 40.0])
def test_taps_are_the_recursion_in_float64(sigma, length):
    # kernel_taps (float32) against the forward + backward recursion run by scipy's lfilter in
    # float64 on a long line, with the pole scale solved in float64. Long blurs (sigma 20, 40
    # voxels: poles near 1) are where a float32 recursion loses its taps.
    assert (length <= S._TABLE_LEN) == (length == 64)
    want, y = _recursion_taps_f64(sigma ** 2, length)
    taps = np.asarray(S.kernel_taps(length, jnp.float32(sigma ** 2)), np.float64)
    np.testing.assert_allclose(taps, want, rtol=0, atol=2e-7)
    if length == 200:
        L = (len(y) - 1) // 2
        assert abs(taps[0] + 2 * taps[1:].sum() - (1.0 if sigma < 40 else y[L - 199:L + 200].sum())) < 1e-4


def test_tap_table_is_the_recursion_everywhere():
    # 160 variances from 0 to 1e5 voxel^2, densest where the taps change fastest (short blurs): the
    # table's read against the float64 recursion (it is within float32 rounding of the closed form)
    var = np.concatenate([np.linspace(0, 3, 50), np.linspace(0.4, 0.9, 40), np.geomspace(3, 1e5, 70)])
    for v in var:
        want, _ = _recursion_taps_f64(float(v), S._TABLE_LEN)
        got = np.asarray(S._table_taps(S._TABLE_LEN, jnp.float32(v)), np.float64)
        np.testing.assert_allclose(got, want, rtol=0, atol=1.5e-7, err_msg=f"variance {v}")
    # and it is the path a default grid's blur takes (64 voxels + 3)
    np.testing.assert_array_equal(np.asarray(S.kernel_taps(67, jnp.float32(5.0))),
                                  np.asarray(S._table_taps(67, jnp.float32(5.0))))


@pytest.mark.parametrize("length", [200, 64])
def test_taps_gradients(length):
    for var in (0.3, 9.0, 900.0):
        check_grads(lambda v: S.kernel_taps(length, v), (jnp.float32(var),), order=1, modes=["fwd", "rev"],
                    eps=max(var * 1e-2, 1e-2), rtol=2e-2, atol=1e-6)


@pytest.mark.parametrize("sigma", [2.0, 4.0])
def test_impulse_matches_gaussian(sigma):
    n = 33
    out = np.asarray(S.iir_gaussian(impulse_grid(n, (16, 16, 16, 0)), sigma))[..., 0]
    k = np.arange(n) - 16
    g1 = np.exp(-k ** 2 / (2 * sigma ** 2))
    g1 /= g1.sum()
    ref = g1[:, None, None] * g1[None, :, None] * g1[None, None, :]
    assert np.max(np.abs(out - ref)) / ref.max() < 0.02
    assert abs(out.sum() - 1) < 1e-3  # nothing reaches the boundary at these sizes


def test_scan_and_matrix_methods_agree():
    g = jnp.asarray(np.random.default_rng(0).random((10, 12, 9, 2)).astype(np.float32))
    for sigma in (0.0, 0.6, 2.5):
        a = S.iir_gaussian(g, sigma, method="scan")
        b = S.iir_gaussian(g, sigma, method="matrix")
        np.testing.assert_allclose(a, b, atol=2e-5)


def test_zero_boundary_is_exact():
    # An impulse near the grid edge gives the same values as in a bigger grid: the
    # Triggs-Sdika start of the backward pass is the exact zero continuation.
    sigma = 3.0
    small = S.iir_gaussian(impulse_grid(12, (10, 1, 6, 0)), sigma)
    big = S.iir_gaussian(impulse_grid(40, (10 + 14, 1 + 14, 6 + 14, 0)), sigma)
    np.testing.assert_allclose(small, big[14:26, 14:26, 14:26], atol=2e-6, rtol=1e-4)


def test_operator_is_symmetric():
    A = np.asarray(S.axis_operator(20, jnp.float32(9.0)))
    np.testing.assert_allclose(A, A.T, atol=2e-6)


def test_impulse_radially_symmetric_within_2_percent():
    sigma = 4.0
    out = np.asarray(S.iir_gaussian(impulse_grid(41, (20, 20, 20, 0)), sigma))[..., 0]
    peak = out[20, 20, 20]
    shells = {3: [(3, 0, 0), (2, 2, 1), (1, 2, 2), (0, 0, 3)],
              5: [(5, 0, 0), (3, 4, 0), (0, 3, 4), (4, 0, 3)],
              7: [(7, 0, 0), (6, 3, 2), (2, 3, 6), (3, 6, 2)],
              9: [(9, 0, 0), (8, 4, 1), (7, 4, 4), (6, 6, 3), (1, 4, 8)]}
    for r, pts in shells.items():
        v = np.array([out[20 + a, 20 + b, 20 + c] for a, b, c in pts])
        assert (v.max() - v.min()) / peak < 0.02, r
        if r <= 1.75 * sigma:
            assert (v.max() - v.min()) / v.mean() < 0.02, r


def test_small_sigma_tends_to_identity_with_finite_gradients():
    g = jnp.asarray(np.random.default_rng(1).random((6, 6, 6, 1)).astype(np.float32))
    np.testing.assert_allclose(S.iir_gaussian(g, 0.0), g, atol=1e-6)
    np.testing.assert_allclose(S.iir_gaussian(g, 0.05), g, atol=1e-2)
    f = lambda s: jnp.sum(S.iir_gaussian(g, s) * g)
    for s in (0.0, 0.1, 0.5, 0.7, 1.0, 3.0):
        d = jax.grad(f)(jnp.float32(s))
        assert np.isfinite(d)
    # through the identity blend the blurred self-correlation falls smoothly (no jumps)
    ff = jax.jit(f)
    vals = np.array([float(ff(jnp.float32(s))) for s in np.linspace(0.0, 1.5, 31)])
    assert np.all(np.diff(vals) < 1e-4)
    assert np.max(np.abs(np.diff(vals, 2))) < 0.01 * vals[0]


def test_iir_sigma_gradient_matches_finite_differences():
    g = jnp.asarray(np.random.default_rng(2).random((8, 7, 6, 1)).astype(np.float32))
    w = jnp.asarray(np.random.default_rng(3).random((8, 7, 6, 1)).astype(np.float32))
    f = lambda s: jnp.sum(S.iir_gaussian(g, s) * w)
    for s in (0.4, 1.2, 2.5):
        check_grads(f, (jnp.float32(s),), order=1, modes=["rev"], eps=1e-2, rtol=2e-2,
                    atol=2e-2)


# ------------------------------------------------------------------ grid and splat

def test_layout_margin_and_bounds():
    pts, _ = fibonacci_sphere(200, 2.0)
    lay = S.layout_for(pts, max_distance=0.5, resolution=32, margin_sigmas=3)
    lo = np.array(lay.origin)
    hi = lo + lay.voxel * (np.array(lay.shape) - 1)
    assert np.all(lo <= pts.min(0) - 1.5 + 1e-5) and np.all(hi >= pts.max(0) + 1.5 - 1e-5)
    assert max(lay.shape) <= 32 + 3
    hash(lay)  # static, usable as a jit static argument
    with pytest.raises(LookdevError):
        S.layout_for(np.zeros((0, 3)), 1.0)


def test_trilinear_reproduces_linear_functions():
    lay = S.GridLayout((0.0, 0.0, 0.0), 0.5, (6, 5, 4))
    ii, jj, kk = np.meshgrid(*[np.arange(n) for n in lay.shape], indexing="ij")
    xyz = np.stack([ii, jj, kk], -1) * lay.voxel
    grid = jnp.asarray((xyz @ np.array([1.0, -2.0, 0.5]) + 3.0)[..., None].astype(np.float32))
    pts = np.random.default_rng(4).uniform(0.0, 1.4, (50, 3)).astype(np.float32)
    got = S.sample(lay, grid, points=pts)[:, 0]
    np.testing.assert_allclose(got, pts @ np.array([1.0, -2.0, 0.5]) + 3.0, rtol=1e-5, atol=1e-5)
    idx, w = S.splat_weights(lay, pts)
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-6)
    # splat conserves total weight and is the adjoint of sample
    vals = np.random.default_rng(5).random((50, 1)).astype(np.float32)
    g2 = S.splat(lay, idx, w, vals)
    np.testing.assert_allclose(float(g2.sum()), float(vals.sum()), rtol=1e-5)
    np.testing.assert_allclose(float(jnp.sum(g2 * grid)),
                               float(jnp.sum(S.sample(lay, grid, idx=idx, w=w) * vals)), rtol=1e-5)
    # points outside the grid get zero weight
    _, wo = S.splat_weights(lay, np.array([[-1.0, 0.0, 0.0], [10.0, 0.5, 0.5]]))
    assert np.all(wo == 0)


# ------------------------------------------------------------------ scatter term

@pytest.fixture(scope="module")
def sphere_geom():
    pts, nrm = fibonacci_sphere(1500, 1.0)
    pix = pts[::7]
    area = np.full(len(pts), 4 * np.pi / len(pts), np.float32)
    geom = S.prepare(pts, area, pix, max_distance=0.6, resolution=24)
    return geom, pts, nrm


def test_uniform_region_keeps_level(sphere_geom):
    geom, pts, _ = sphere_geom
    E = np.tile(np.array([[0.7, 0.7, 0.7]], np.float32), (len(pts), 1))
    for d in (0.0, 0.1, 0.5):
        out = S.scatter(geom, E, d, jnp.ones(3), jnp.ones(3))
        np.testing.assert_allclose(out, 0.7, rtol=1e-4)


def test_grey_stays_grey_and_tints_apply(sphere_geom):
    geom, pts, nrm = sphere_geom
    lit = np.maximum(nrm @ np.array([0.0, 0.0, 1.0]), 0.0)
    E = np.repeat(lit[:, None], 3, 1).astype(np.float32)
    out = np.asarray(S.scatter(geom, E, 0.4, jnp.ones(3), jnp.ones(3)))
    np.testing.assert_allclose(out[:, 0], out[:, 1], rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(out[:, 0], out[:, 2], rtol=1e-6, atol=1e-7)
    pre, post = jnp.array([1.0, 0.5, 0.25]), jnp.array([0.9, 0.8, 1.0])
    tinted = np.asarray(S.scatter(geom, E, 0.4, pre, post))
    np.testing.assert_allclose(tinted, out * np.asarray(pre * post), rtol=1e-5, atol=1e-7)


def test_scatter_smooths_and_extends_into_shadow(sphere_geom):
    geom, pts, nrm = sphere_geom
    pix = pts[::7]
    lit = np.maximum(nrm @ np.array([0.0, 0.0, 1.0]), 0.0)
    E = np.repeat(lit[:, None], 3, 1).astype(np.float32)
    short = np.asarray(S.scatter(geom, E, 0.05, jnp.ones(3), jnp.ones(3)))[:, 0]
    long = np.asarray(S.scatter(geom, E, 0.5, jnp.ones(3), jnp.ones(3)))[:, 0]
    # just past the terminator there is light only with the longer distance
    band = (pix[:, 2] < -0.1) & (pix[:, 2] > -0.3)
    assert long[band].mean() > short[band].mean() + 0.02
    # short distance stays close to the local irradiance
    lit_pix = np.maximum(pix[:, 2], 0.0)
    assert np.mean(np.abs(short - lit_pix)) < 0.05


def test_per_material_grids_do_not_bleed():
    a_pts, a_n = fibonacci_sphere(600, 1.0, (-1.6, 0, 0))
    b_pts, b_n = fibonacci_sphere(600, 1.0, (1.6, 0, 0))
    area = np.full(600, 1.0, np.float32)
    E_a = np.ones((600, 3), np.float32)
    E_b = np.zeros((600, 3), np.float32)
    # own grid: the dark sphere stays dark
    gb = S.prepare(b_pts, area, b_pts[::5], max_distance=0.8, resolution=16)
    assert float(jnp.max(S.scatter(gb, E_b, 0.8, jnp.ones(3), jnp.ones(3)))) == 0.0
    # a shared grid (concatenated samples) bleeds the lit sphere into the dark one
    pts = np.concatenate([a_pts, b_pts])
    g = S.prepare(pts, np.concatenate([area, area]), b_pts[::5], max_distance=0.8, resolution=16)
    shared = S.scatter(g, np.concatenate([E_a, E_b]), 0.8, jnp.ones(3), jnp.ones(3))
    assert float(jnp.max(shared)) > 0.01


def test_scatter_gradients(sphere_geom):
    geom, pts, nrm = sphere_geom
    lit = np.maximum(nrm @ np.array([0.3, 0.0, 1.0]) / np.hypot(0.3, 1.0), 0.0)
    E = jnp.asarray(np.repeat(lit[:, None], 3, 1).astype(np.float32))
    w = jnp.asarray(np.random.default_rng(6).random((geom.idx_pix.shape[0], 3)), jnp.float32)

    def f(d, pre, post):
        return jnp.sum(S.scatter(geom, E, d, pre, post) * w)

    pre = jnp.array([1.0, 0.8, 0.6])
    post = jnp.array([0.9, 1.0, 0.7])
    check_grads(f, (jnp.float32(0.3), pre, post), order=1, modes=["rev"], eps=1e-3,
                rtol=3e-2, atol=3e-2)
    g0 = jax.grad(lambda d: f(d, pre, post))(jnp.float32(0.0))
    assert np.isfinite(g0)


def test_scatter_jits_with_static_layout(sphere_geom):
    geom, pts, _ = sphere_geom
    E = jnp.ones((len(pts), 3), jnp.float32)
    fn = jax.jit(lambda g, e, d: S.scatter(g, e, d, jnp.ones(3), jnp.ones(3)))
    np.testing.assert_allclose(fn(geom, E, 0.2), 1.0, rtol=1e-4)

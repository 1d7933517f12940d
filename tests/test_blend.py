"""Tests for lookdev.blend.smooth_max: bounds, exact limits, smoothness, finite gradients."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

from lookdev.shading.blend import blend_bound, smooth_max

rng = np.random.default_rng(0)
D = rng.uniform(0, 2, 400).astype(np.float32)
S = rng.uniform(0, 2, 400).astype(np.float32)
f_jit = jax.jit(smooth_max)


def test_at_least_max_and_within_bound():
    for b in (0.0, 0.05, 0.3, 0.7, 1.0):
        f = np.asarray(f_jit(D, S, b))
        m = np.maximum(D, S)
        assert np.all(f >= m)
        assert np.all(f - m <= np.asarray(blend_bound(D, S, b)) * (1 + 1e-5) + 1e-7)


def test_exact_limits():
    s = jnp.asarray(S)
    np.testing.assert_array_equal(f_jit(jnp.zeros_like(s), s, 0.37), s)
    np.testing.assert_array_equal(f_jit(s, jnp.zeros_like(s), 0.37), s)
    np.testing.assert_array_equal(f_jit(D, S, 0.0), np.maximum(D, S))   # hard max
    np.testing.assert_allclose(f_jit(D, S, 1.0), D + S, rtol=1e-6)      # plain sum
    # the bound is reached at d == s
    np.testing.assert_allclose(f_jit(S, S, 0.4), S * 2 ** 0.4, rtol=1e-6)
    assert float(f_jit(0.0, 0.0, 0.5)) == 0.0


def test_p_norm_matches_independent_formula():
    b = 0.25
    ref = (D.astype(np.float64) ** 4 + S.astype(np.float64) ** 4) ** 0.25
    np.testing.assert_allclose(f_jit(D, S, b), ref, rtol=2e-6)


def test_gap_and_bound_shrink_as_blend_decreases():
    """blend.py's bound: 0 <= f - max(d, s) <= (2^blend - 1) * max(d, s), reached at d == s. As blend
    falls from 1 to 0 the largest gap over a sample that includes d == s points equals that bound and
    shrinks strictly, to exactly 0 (a hard max) at blend = 0."""
    d = np.concatenate([D, S])  # the second half has d == s: where the bound is reached
    s = np.concatenate([S, S])
    prev = None
    for b in np.linspace(1, 0, 11):
        gap = float(jnp.max(f_jit(d, s, b) - jnp.maximum(d, s)))
        bound = float(jnp.max(blend_bound(d, s, b)))
        np.testing.assert_allclose(gap, bound, rtol=1e-5, atol=1e-7, err_msg=f"blend {b}")
        np.testing.assert_allclose(bound, (2.0 ** b - 1.0) * float(np.max(s)), rtol=1e-6, atol=1e-7)
        if prev is not None:
            assert gap < prev - 0.01, (b, gap, prev)  # each 0.1 step of blend takes > 0.01 off
        prev = gap
    assert prev == 0.0


def test_per_channel_broadcast():
    d = jnp.array([[0.1, 0.5, 0.9]])
    s = jnp.array([[0.9, 0.5, 0.1]])
    out = smooth_max(d, s, jnp.float32(0.3))
    assert out.shape == (1, 3)
    np.testing.assert_allclose(out[0, 0], out[0, 2], rtol=1e-6)


def test_gradients_finite_everywhere():
    gf = jax.jit(jax.grad(lambda d, s, b: jnp.sum(smooth_max(d, s, b)), argnums=(0, 1, 2)))
    pts = [(0.0, 0.0), (0.0, 1.0), (1.0, 0.0), (1.0, 1.0), (0.3, 0.7)]
    for b in (0.0, 1e-6, 0.1, 0.5, 1.0):
        for d, s in pts:
            g = gf(jnp.float32(d), jnp.float32(s), jnp.float32(b))
            assert all(np.isfinite(float(x)) for x in g), (d, s, b, g)
    # d = 0 with blend = 1 (plain sum): derivative w.r.t. d is 1
    gd = gf(jnp.float32(0.0), jnp.float32(0.5), jnp.float32(1.0))[0]
    np.testing.assert_allclose(gd, 1.0, rtol=1e-6)


def test_first_derivative_continuous_across_diagonal():
    # For blend > 0 the gradient is continuous across d == s (the hard max is not).
    g = jax.jit(jax.grad(lambda d, s: smooth_max(d, s, 0.3), argnums=0))
    s = jnp.float32(0.6)
    below = float(g(s - 1e-4, s))
    at = float(g(s, s))
    above = float(g(s + 1e-4, s))
    assert abs(below - at) < 2e-3 and abs(above - at) < 2e-3
    # and across d -> 0
    assert abs(float(g(jnp.float32(1e-4), s)) - float(g(jnp.float32(0.0), s))) < 1e-3


def test_check_grads():
    d = jnp.asarray(D[:20] + 0.05)
    s = jnp.asarray(S[:20] + 0.05)
    f = lambda d, s, b: jnp.sum(smooth_max(d, s, b) * jnp.linspace(0.5, 1.5, 20))
    for b in (0.1, 0.5, 0.9):
        check_grads(f, (d, s, jnp.float32(b)), order=1, modes=["rev"], eps=1e-3, rtol=2e-2,
                    atol=2e-2)

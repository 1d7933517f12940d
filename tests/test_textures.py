"""Tests for lookdev.textures: cellular F1/F2, fBm, per-object jitter."""
import os
import subprocess
import sys

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

from lookdev.shading import textures as T

PTS = np.random.default_rng(0).uniform(-5, 5, (3000, 3)).astype(np.float32)


def test_cellular_deterministic_ordered_and_in_range():
    f1, f2 = T.cellular(PTS)
    f1b, f2b = T.cellular(PTS)
    np.testing.assert_array_equal(f1, f1b)
    np.testing.assert_array_equal(f2, f2b)
    f1, f2 = np.asarray(f1), np.asarray(f2)
    assert np.all(f1 >= 0) and np.all(f1 <= f2)
    assert np.all(f1 < np.sqrt(3)) and np.all(f2 < 2.5)
    assert np.all(np.isfinite(f1)) and np.all(np.isfinite(f2))
    assert f1.std() > 0.05  # it is a pattern, not a constant
    # a different seed gives a different pattern
    assert not np.allclose(np.asarray(T.cellular(PTS, seed=3)[0]), f1)


def test_cellular_zero_at_feature_point():
    # recover a feature point: the jittered point of cell (2, -1, 0)
    ix, iy, iz = (jnp.array([v], jnp.int32) for v in (2, -1, 0))
    feat = np.array([float(T._u01(T._hash_u32(ix, iy, iz, s))[0]) for s in (0, 1, 2)])
    p = np.array([[2, -1, 0]], np.float32) + feat.astype(np.float32)
    f1, f2 = T.cellular(p)
    assert float(f1[0]) < 1e-3 and float(f2[0]) > 0.05
    # gradient w.r.t. the amplitude is finite there (and equals F1)
    g = jax.grad(lambda a: jnp.sum(T.cellular_texture(p, a)))(1.0)
    assert np.isfinite(g)


def test_cellular_matches_brute_force():
    # independent check: nearest of all feature points in a 7^3 block of cells
    cells = np.stack(np.meshgrid(*[np.arange(-3, 4)] * 3, indexing="ij"), -1).reshape(-1, 3)
    ix, iy, iz = (jnp.asarray(cells[:, k], jnp.int32) for k in range(3))
    feat = np.stack([np.asarray(T._u01(T._hash_u32(ix, iy, iz, s))) for s in (0, 1, 2)], 1) + cells
    q = np.random.default_rng(1).uniform(-1.5, 1.5, (200, 3)).astype(np.float32)
    d = np.sort(np.linalg.norm(q[:, None] - feat[None], axis=2), axis=1)
    f1, f2 = T.cellular(q)
    np.testing.assert_allclose(f1, d[:, 0], atol=1e-5)
    np.testing.assert_allclose(f2, d[:, 1], atol=1e-5)


def test_fbm_range_determinism_and_amplitude_gradient():
    n = np.asarray(T.fbm(PTS))
    assert np.all(np.abs(n) <= 1.0) and n.std() > 0.05
    np.testing.assert_array_equal(n, np.asarray(T.fbm(PTS)))
    g = np.asarray(T.gradient_noise(PTS))
    assert np.all(np.abs(g) <= 1.0)
    # value noise at lattice points is exactly 0 (gradient noise)
    assert float(jnp.max(jnp.abs(T.gradient_noise(np.array([[1.0, 2.0, -3.0]]))))) == 0.0
    check_grads(lambda a: jnp.sum(T.fbm(PTS[:50], amplitude=a)), (jnp.float32(0.7),), order=1,
                modes=["rev"], eps=1e-3, rtol=2e-2)
    check_grads(lambda a: jnp.sum(T.cellular_texture(PTS[:50], a, 0.5)), (jnp.float32(0.7),),
                order=1, modes=["rev"], eps=1e-3, rtol=2e-2)


def test_jitter_numbers_deterministic_across_runs():
    a = T.jitter_numbers("grape-07")
    assert np.all(np.abs(a) <= 1)
    np.testing.assert_array_equal(a, T.jitter_numbers("grape-07"))
    assert not np.allclose(a, T.jitter_numbers("grape-08"))
    # a fresh interpreter (new hash salt) gives the same numbers
    code = "from lookdev.shading.textures import jitter_numbers; print(list(map(float, jitter_numbers('grape-07'))))"
    env = dict(os.environ, PYTHONHASHSEED="123", JAX_PLATFORMS="cpu")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env,
                         cwd=os.path.dirname(os.path.dirname(__file__)), check=True).stdout
    np.testing.assert_allclose(eval(out), a, rtol=0, atol=1e-7)


def test_jitter_colour():
    c = jnp.array([0.30, 0.45, 0.10])
    np.testing.assert_allclose(T.jitter("grape-01", 0.0, 0.0, c), c, atol=1e-5)  # identity
    a = np.asarray(T.jitter("grape-01", 0.05, 0.1, c))
    b = np.asarray(T.jitter("grape-02", 0.05, 0.1, c))
    assert not np.allclose(a, b) and np.all(a >= 0)
    np.testing.assert_array_equal(a, np.asarray(T.jitter("grape-01", 0.05, 0.1, c)))
    # value-only jitter keeps hue: Oklab hue angle unchanged
    lab0, lab1 = np.asarray(T.rgb_to_oklab(c)), np.asarray(T.rgb_to_oklab(T.jitter("x", 0.0, 0.2, c)))
    np.testing.assert_allclose(np.arctan2(lab1[2], lab1[1]), np.arctan2(lab0[2], lab0[1]), atol=1e-4)
    # grey stays grey under hue rotation (a = b = 0)
    g = jnp.array([0.4, 0.4, 0.4])
    np.testing.assert_allclose(T.jitter("y", 0.3, 0.0, g), g, atol=1e-4)
    # round trip and gradients
    np.testing.assert_allclose(T.oklab_to_rgb(T.rgb_to_oklab(c)), c, atol=1e-5)
    check_grads(lambda h, v: jnp.sum(T.jitter("grape-01", h, v, c)), (0.05, 0.1), order=1,
                modes=["rev"], eps=1e-3, rtol=3e-2, atol=1e-3)
    gz = jax.grad(lambda col: jnp.sum(T.jitter("z", 0.1, 0.1, col)))(jnp.zeros(3))
    assert np.all(np.isfinite(gz))


def test_dimple_normals_unit_and_zero_amount_identity():
    n = np.tile(np.array([[0.0, 0.0, 1.0]], np.float32), (100, 1))
    out = T.dimple_normals(PTS[:100], n, 0.0, 1.0)
    np.testing.assert_allclose(out, n, atol=1e-6)
    out = T.dimple_normals(PTS[:100], n, 0.5, 1.0)
    np.testing.assert_allclose(np.linalg.norm(out, axis=1), 1.0, atol=1e-5)
    assert np.max(np.abs(out - n)) > 0.01

"""The numpy shadow z-buffer's two paths: shared vertices projected once, and near-plane clipping."""
import numpy as np
import trimesh

from lookdev.geometry import shadows
from lookdev.geometry.camera import look_at_view


def _ball():
    m = trimesh.creation.icosphere(subdivisions=3, radius=2.0)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


def test_shared_vertices_give_the_map_of_unshared_corners():
    """Projecting each vertex once must give exactly the map of the same triangles with their
    own copies of every corner (the same numbers, a sixth of the projections), and the
    rasterizer's map."""
    v, f = _ball()
    soup_v, soup_f = v[f].reshape(-1, 3), np.arange(3 * len(f)).reshape(-1, 3)
    V = look_at_view(np.array([1.0, 7.0, 3.0]), np.zeros(3))
    ortho = shadows._ortho(-3, 3, -3, 3, 1.0, 20.0)
    persp = shadows._persp(-0.5, 0.5, -0.5, 0.5, 1.0, 20.0)
    for proj in (ortho, persp):
        a = shadows.depth_map(v, f, V, proj, 48)
        b = shadows.depth_map(soup_v, soup_f, V, proj, 48)
        assert np.isfinite(a).sum() > 300 and np.array_equal(a, b)
        ref = shadows.depth_map(v, f, V, proj, 48, backend="raster")   # and both are right
        fin = np.isfinite(ref)
        assert np.array_equal(np.isfinite(a), fin)
        np.testing.assert_allclose(a[fin], ref[fin], rtol=1e-5)


def test_triangles_through_the_near_plane_are_clipped_like_the_raster_backend():
    """A floor running under the eye crosses a perspective map's near plane: the numpy map clips
    it on the host and must agree with lookdev's rasterizer (its own clipping)."""
    floor_v = np.array([[-50, -1, -50], [50, -1, -50], [50, -1, 50], [-50, -1, 50]], np.float64)
    floor_f = np.array([[0, 1, 2], [0, 2, 3]])
    V = look_at_view(np.array([0.0, 0.0, 0.0]), np.array([0.0, -0.3, -1.0]))
    proj = shadows._persp(-1, 1, -1, 1, 0.5, 100.0)
    q = floor_v @ V[:3, :3].T + V[:3, 3]
    assert np.any(-q[:, 2] < 0.5) and np.any(-q[:, 2] > 0.5)   # the floor does cross the near plane
    a = shadows.depth_map(floor_v, floor_f, V, proj, 64)
    ref = shadows.depth_map(floor_v, floor_f, V, proj, 64, backend="raster")
    fin = np.isfinite(ref)
    assert fin.sum() > 1000 and np.array_equal(np.isfinite(a), fin)
    np.testing.assert_allclose(a[fin], ref[fin], rtol=1e-5)


def test_to_device_compiles_nothing_and_keeps_the_bits(caplog):
    """raster.to_device moves host arrays without the per-shape XLA program jnp.asarray compiles
    (a cold 1.3M-triangle render compiled ~20 of them), with numpy's float32 rounding."""
    import logging

    import jax
    import jax.numpy as jnp

    from lookdev.geometry.raster import to_device

    x = np.random.default_rng(3).standard_normal((37, 5)) * 1e3   # a shape nothing else uses
    with caplog.at_level(logging.WARNING), jax.log_compiles():
        a = to_device(x, np.float32)
        b = to_device(np.arange(41, dtype=np.int32))
    assert not [r for r in caplog.records if "Compiling" in r.getMessage()]
    assert a.dtype == jnp.float32 and np.array_equal(np.asarray(a), x.astype(np.float32))
    assert np.array_equal(np.asarray(a), np.asarray(jnp.asarray(x, jnp.float32)))
    assert b.dtype == jnp.int32 and np.array_equal(np.asarray(b), np.arange(41))

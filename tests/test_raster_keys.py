"""The rasterizer's one-scatter depth test (int64 (depth, id) keys, k x k windows; issue #14):
signed depths, signed zeros, images smaller than a tile, peeling there, and no recompiles."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np

from lookdev.geometry import raster

from test_raster import brute_force


def _quads(zs, half=0.6, w=1.0):
    """Axis-aligned squares in clip space (w = 1: NDC = clip), one per z, two triangles each."""
    clip, faces = [], []
    for q, z in enumerate(zs):
        s = half / (q + 1)  # nested: every square covers the centre
        clip += [[-s, -s, z, w], [s, -s, z, w], [s, s, z, w], [-s, s, z, w]]
        faces += [[4 * q, 4 * q + 1, 4 * q + 2], [4 * q, 4 * q + 2, 4 * q + 3]]
    return np.asarray(clip, np.float32), np.asarray(faces, np.int32)


def test_negative_and_mixed_sign_depths_order_like_floats():
    # NDC z of both signs: the int key of a negative float must still order as the float does
    res = (24, 24)
    for zs in ([-0.5, -0.25, -0.75], [0.3, -0.1, 0.2], [-1.0, 1.0, 0.0]):
        for order in (1, -1):  # submission order does not matter
            clip, faces = _quads(zs)
            faces = faces[::order].copy()
            r = raster.rasterize(clip, faces, res)
            tid, depth = np.asarray(r.tri_id), np.asarray(r.depth)
            ref_tri, _, ref_depth, amb = brute_force(clip, faces, *res)
            ok = ~amb
            assert ok[12, 12]
            np.testing.assert_array_equal(tid[ok], ref_tri[ok])
            cov = tid >= 0
            np.testing.assert_allclose(depth[cov], ref_depth[cov], atol=1e-6)
            assert abs(depth[12, 12] - min(zs)) < 1e-6  # the nearest quad at the centre
            assert np.all(np.isinf(depth[~cov]))


def test_signed_zero_depths_tie_to_the_larger_id():
    # z = -0.0 and z = +0.0 are equal depths: the larger face id wins, whichever has which sign
    sq, f = _quads([0.0], half=0.5)
    clip = np.concatenate([sq, sq])  # one square twice: faces 0, 1 on corners 0-3, faces 2, 3 on 4-7
    faces = np.concatenate([f, f + 4])
    for negative in (slice(0, 4), slice(4, 8)):  # the smaller ids at -0.0, then the larger ones
        c = clip.copy()
        c[negative, 2] = -0.0
        r = raster.rasterize(c, faces, (16, 16))
        tid = np.asarray(r.tri_id)
        assert (tid >= 0).sum() > 20
        assert set(np.unique(tid)) == {-1, 2, 3}
        assert np.all(np.asarray(r.depth)[tid >= 0] == 0.0)


def test_images_smaller_than_a_tile_and_odd_sizes():
    # 8 x 8 tiles hang over the image edge (the buffers' margin): same as the brute force
    rng = np.random.default_rng(3)
    pts = rng.uniform(-1.3, 1.3, (30, 2))
    z = rng.uniform(-0.9, 0.9, (30, 1))
    clip = np.concatenate([pts, z, np.ones((30, 1))], 1).astype(np.float32)
    faces = np.arange(30, dtype=np.int32).reshape(10, 3)
    for res in ((5, 3), (13, 21)):
        r = raster.rasterize(clip, faces, res)
        ref_tri, ref_bary, ref_depth, amb = brute_force(clip, faces, *res)
        ok = ~amb
        assert ok.mean() > 0.7 and (ref_tri[ok] >= 0).sum() > 5
        np.testing.assert_array_equal(np.asarray(r.tri_id)[ok], ref_tri[ok])
        cov = ok & (ref_tri >= 0)
        np.testing.assert_allclose(np.asarray(r.depth)[cov], ref_depth[cov], atol=1e-5)
        np.testing.assert_allclose(np.asarray(r.bary)[cov], ref_bary[cov][:, 1:], atol=2e-4)
        # the second layer: the floor is read through the same windows
        r2 = raster.rasterize(clip, faces, res, depth_floor=r.depth)
        d1, d2 = np.asarray(r.depth), np.asarray(r2.depth)
        assert np.all(d2[np.isfinite(d2)] > d1[np.isfinite(d2)])
        # brute force of the second layer: drop each pixel's front triangle, take the nearest rest
        t1 = np.asarray(r.tri_id)
        expect = np.full(res, np.inf)
        for f in range(len(faces)):
            tf, _, df, _ = brute_force(clip, faces[f:f + 1], *res)
            behind = (tf >= 0) & (t1 >= 0) & (t1 != f) & (df > d1 + 1e-6)
            expect = np.where(behind, np.minimum(expect, df), expect)
        sure = ok & np.isfinite(expect)
        assert sure.sum() > 3
        np.testing.assert_allclose(d2[sure], expect[sure], atol=1e-5)


def test_bary_of_rasterize_is_barycentrics_and_repeat_calls_do_not_recompile():
    rng = np.random.default_rng(5)
    clip = np.concatenate([rng.uniform(-1, 1, (60, 2)), rng.uniform(-0.5, 0.5, (60, 1)),
                           np.ones((60, 1))], 1).astype(np.float32)
    faces = np.arange(60, dtype=np.int32).reshape(20, 3)
    res = (24, 24)
    r = raster.rasterize(clip, faces, res)
    normals = jnp.asarray(rng.normal(size=(60, 3)), jnp.float32)
    raster.interpolate(normals, r, faces)
    # rasterize's own barycentrics are barycentrics() of its triangle ids under jit, bit for bit
    # (what a fit computes for clip gradients; eager op-by-op maths rounds differently)
    b = jax.jit(raster.barycentrics)(jnp.asarray(clip), jnp.asarray(faces), r.tri_id)
    np.testing.assert_array_equal(np.asarray(r.bary), np.asarray(b))
    programs = (raster._tri_setup, raster._raster_one, raster._interpolate)
    sizes = [p._cache_size() for p in programs]
    for shift in (0.01, -0.02):  # moved vertices, same shapes and similar tile counts
        moved = clip + np.float32(shift) * np.array([1, 1, 0, 0], np.float32)
        r2 = raster.rasterize(moved, faces, res)
        jax.block_until_ready(raster.interpolate(normals, r2, faces))
    assert [p._cache_size() for p in programs] == sizes
    # another resolution of the same mesh reuses the triangle set-up program (H, W are arguments)
    raster.rasterize(clip, faces, (40, 32))
    assert raster._tri_setup._cache_size() == sizes[0]

"""Rasterizer tests against independent references (brute-force numpy, analytic areas, FD)."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from jax.test_util import check_grads

from lookdev.geometry import camera, raster
from lookdev.io.errors import LookdevError


def brute_force(clip, faces, H, W):
    """Independent reference: every triangle at every pixel, 2D-homogeneous barycentrics.

    Returns tri (H,W), bary (H,W,3), depth (H,W), and `ambiguous` (H,W) bool marking pixels
    where a covering triangle has the centre within 1e-4 of an edge or two depths nearly tie.
    """
    c = np.asarray(clip, np.float64)
    j, i = np.meshgrid(np.arange(W), np.arange(H))
    xn = (j + 0.5) / W * 2 - 1
    yn = 1 - (i + 0.5) / H * 2
    p = np.stack([xn, yn, np.ones_like(xn)], -1)  # (H,W,3)
    best = np.full((H, W), np.inf)
    second = np.full((H, W), np.inf)
    tri = np.full((H, W), -1)
    bary = np.zeros((H, W, 3))
    amb = np.zeros((H, W), bool)
    for f, (a, b, d) in enumerate(faces):
        M = np.stack([c[a, [0, 1, 3]], c[b, [0, 1, 3]], c[d, [0, 1, 3]]], 1)  # columns = vertices
        if abs(np.linalg.det(M)) < 1e-12:
            continue
        u = p @ np.linalg.inv(M).T  # u = M^-1 p  (= bary / w_at_pixel)
        s = u.sum(-1, keepdims=True)
        bb = u / s
        inside = np.all(bb >= 0, -1) & (s[..., 0] > 0)
        z = bb @ c[[a, b, d], 2]
        w = bb @ c[[a, b, d], 3]
        zn = z / w
        inside &= (zn >= -1) & (zn <= 1)
        near_edge = inside & (bb.min(-1) < 1e-4)
        amb |= near_edge | ((~inside) & (bb.min(-1) > -1e-4) & (s[..., 0] > 0))
        upd = inside & (zn < best)
        second = np.where(inside, np.where(upd, best, np.minimum(second, zn)), second)
        best = np.where(upd, zn, best)
        tri = np.where(upd, f, tri)
        bary = np.where(upd[..., None], bb, bary)
    with np.errstate(invalid="ignore"):
        amb |= np.isfinite(second) & (np.abs(second - best) < 1e-5)
    return tri, bary, best, amb


H0, W0 = 32, 40  # one resolution for (almost) every test: the kernels compile once


def random_scene(seed, n=12):
    rng = np.random.default_rng(seed)
    centres = rng.uniform(-1.2, 1.2, (n, 1, 3)) * [1, 1, 0.5]
    tris = centres + rng.normal(0, 0.5, (n, 3, 3))
    world = tris.reshape(-1, 3).astype(np.float32)
    faces = np.arange(3 * n, dtype=np.int32).reshape(n, 3)
    view = camera.view_matrix([0.3, 0.2, 4.0], [0, 0, 0], [0, 1, 0])
    proj = camera.perspective(50, 1.25, 0.5, 10)
    return camera.to_clip(world, view, proj), faces


def _matches_brute_force(clip, faces, min_unambiguous):
    """Rasterize at (H0, W0) and assert tri ids and barycentrics equal the brute-force reference
    wherever the reference is unambiguous. Returns (raster, covered mask, reference depth)."""
    r = raster.rasterize(clip, faces, (H0, W0))
    tri, bary, depth, amb = brute_force(clip, faces, H0, W0)
    ok = ~amb
    assert ok.mean() > min_unambiguous
    np.testing.assert_array_equal(np.asarray(r.tri_id)[ok], tri[ok])
    cov = ok & (tri >= 0)
    np.testing.assert_allclose(np.asarray(r.bary)[cov], bary[cov][:, 1:], atol=2e-4)
    return r, cov, depth


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_matches_brute_force(seed):
    clip, faces = random_scene(seed)
    r, cov, depth = _matches_brute_force(clip, faces, min_unambiguous=0.8)
    assert cov.sum() > 100
    np.testing.assert_allclose(np.asarray(r.depth)[cov], depth[cov], atol=1e-5)
    assert np.all(np.isinf(np.asarray(r.depth)[np.asarray(r.tri_id) < 0]))


def test_tiny_triangles_match_brute_force_and_deterministic():
    # ~1-4 px triangles (tile classes 1 and 2), shuffled face order, closed mesh seen from outside
    m = trimesh.creation.icosphere(subdivisions=3)
    V = np.asarray(m.vertices, np.float32)
    F = np.asarray(m.faces, np.int32)[np.random.default_rng(1).permutation(len(m.faces))]
    view = camera.view_matrix([0.3, 0.5, 2.2], [0, 0, 0], [0, 1, 0])
    clip = camera.to_clip(V, view, camera.perspective(60, W0 / H0, 0.1, 10))
    r, _, _ = _matches_brute_force(clip, F, min_unambiguous=0.9)
    r2 = raster.rasterize(clip, F, (H0, W0))
    for a, b in zip(r, r2):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))


def test_large_triangles_and_clipping_match_brute_force():
    # big triangles (chunked path) and one crossing the near plane / eye plane
    world = np.array(
        [[-3, -2, -1], [3, -2.5, -1.5], [0, 3, -2],  # big, behind the others
         [-1, -1, 0.5], [1.5, -0.5, 0.3], [0.2, 1.2, 0.0],
         [-2, -0.3, 5.0], [2, -0.6, -3.0], [0.0, 0.8, -2.0]],  # crosses near plane & eye
        np.float32)
    faces = np.arange(9, dtype=np.int32).reshape(3, 3)
    view = camera.view_matrix([0, 0, 4.0], [0, 0, 0], [0, 1, 0])
    H, W = H0, W0
    clip = camera.to_clip(world, view, camera.perspective(60, W / H, 0.5, 20))
    r = raster.rasterize(clip, faces, (H, W))
    tri, bary, depth, amb = brute_force(clip, faces, H, W)
    ok = ~amb
    np.testing.assert_array_equal(np.asarray(r.tri_id)[ok], tri[ok])
    assert {0, 1, 2} <= set(np.unique(tri[ok]))
    cov = ok & (tri >= 0)
    np.testing.assert_allclose(np.asarray(r.bary)[cov], bary[cov][:, 1:], atol=2e-4)


def _unbalanced_buckets(clip, faces, res):
    """Each tile class's padded size as the triangle set-up's own counts give it, before
    raster._rebalance moves anything (the program the view compiled before it)."""
    V, F = len(clip), len(faces)
    cp = np.zeros((raster._bucket(V + 1, 2048), 4), np.float32)
    cp[:V], cp[V:, 3] = clip, 1.0
    fp = raster._pad_bucket(np.asarray(faces, np.int32), raster._bucket(F + 1, 2048), 0)
    out = raster._tri_setup(jnp.asarray(cp), jnp.asarray(fp), jnp.zeros((3, 3, 16), jnp.float32),
                            jnp.full((16,), -1, jnp.int32), jnp.asarray([res, res], jnp.int32), cull=None)
    return [raster._item_bucket(n) for n in np.asarray(out[3][4][0])]


def test_tile_classes_rebalanced_into_padding_match_brute_force():
    # 5,120 triangles at 96^2: the 4x4 class has 742 work items, a 1,024 pad; moving some of its
    # triangles into the other classes' padding gets it to 512, and the raster stays exact
    m = trimesh.creation.icosphere(subdivisions=4)
    V = np.asarray(m.vertices, np.float32)
    F = np.asarray(m.faces, np.int32)
    view = camera.view_matrix([0.3, 0.5, 2.2], [0, 0, 0], [0, 1, 0])
    clip = np.asarray(camera.to_clip(V, view, camera.perspective(60, 1.0, 0.1, 10)), np.float32)
    res = 96
    before = _unbalanced_buckets(clip, F, res)
    sizes = raster.tile_items(clip, F, (res, res))
    assert before == [4096, 8192, 1024, 512]
    assert sizes == (4096, 8192, 512, 512)
    r = raster.rasterize(clip, F, (res, res))
    tri, bary, depth, amb = brute_force(clip, F, res, res)
    ok = ~amb
    assert ok.mean() > 0.9
    np.testing.assert_array_equal(np.asarray(r.tri_id)[ok], tri[ok])
    cov = ok & (tri >= 0)
    assert cov.sum() > 3000
    # (float32 barycentrics of grazing slivers at the limb: one pixel of 5,190 is 1.1e-3 off)
    np.testing.assert_allclose(np.asarray(r.bary)[cov], bary[cov][:, 1:], atol=1.5e-3)
    np.testing.assert_allclose(np.asarray(r.depth)[cov], depth[cov], atol=1e-5)


def test_rebalance_moves_triangles_only_into_padding():
    # 600 triangles with 3x3 boxes in the 4x4 class (one tile each: 600 items, a 1,024 pad), 100
    # with 2x2 boxes in the 2x2 class (100 items, 412 of padding) and 512 with 8x8 boxes filling
    # the 8x8 class's 512; the empty 1x1 class pads to 512
    nx = np.array([3] * 600 + [2] * 100 + [8] * 512, np.int32)
    ny = nx.copy()
    cls = np.array([2] * 600 + [1] * 100 + [3] * 512, np.int32)
    nt = np.ones(len(cls), np.int64)
    per_class = np.array([[0, 100, 600, 512], [0, 100, 600, 512]], np.int32)
    c2, n2 = raster._rebalance(cls, nt, lambda: (nx, ny), per_class)
    # every triangle keeps a tiling of its whole box in its (new) class
    for c in range(4):
        sel = c2 == c
        np.testing.assert_array_equal(n2[sel], raster._box_tiles(nx[sel], ny[sel], raster._TILES[c]))
    count = np.bincount(c2, weights=n2, minlength=4)
    assert [raster._item_bucket(n) for n in count] == [512, 512, 512, 512]   # the 4x4 class halved, none grew
    # the fewest moved, 88, into the 2x2 class at 4 tiles each (the 1x1 class would need 9 each:
    # 792 items, more than its 512)
    assert list(count) == [0, 100 + 88 * 4, 512, 512]
    assert np.array_equal(cls, [2] * 600 + [1] * 100 + [3] * 512)   # the inputs are not changed
    c3, n3 = raster._rebalance(cls, nt, lambda: (nx, ny), per_class)
    np.testing.assert_array_equal(c2, c3)
    np.testing.assert_array_equal(n2, n3)


def test_watertight_shared_edges():
    # a fan of triangles around a centre: every covered pixel exactly once, no holes
    n = 17
    ang = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pts = np.concatenate([[[0.03, -0.01]], 0.9 * np.stack([np.cos(ang), np.sin(ang)], 1)])
    clip = np.concatenate([pts, np.zeros((n + 1, 1)), np.ones((n + 1, 1))], 1).astype(np.float32)
    faces = np.array([[0, 1 + k, 1 + (k + 1) % n] for k in range(n)], np.int32)
    H, W = H0, W0
    r = raster.rasterize(clip, faces, (H, W))
    # count coverage per pixel with each triangle alone
    count = np.zeros((H, W), int)
    for f in range(n):
        rf = raster.rasterize(clip, faces[f:f + 1], (H, W))
        count += np.asarray(rf.tri_id) >= 0
    covered = np.asarray(r.tri_id) >= 0
    assert count.max() == 1  # shared edges never double-covered
    np.testing.assert_array_equal(covered, count == 1)
    # polygon area (in pixels) vs covered pixel count
    poly = (pts[1:] + 1) * [W / 2, H / 2]
    area = 0.5 * abs(np.sum(poly[:, 0] * np.roll(poly[:, 1], -1) - np.roll(poly[:, 0], -1) * poly[:, 1]))
    assert abs(covered.sum() - area) < 0.03 * area


def test_exact_grid_edges_tie_rule():
    # two triangles forming a square whose edges pass exactly through pixel centres
    H, W = H0, W0
    # pixel centre x = j + 0.5  <-> ndc x = (j + 0.5) / (W / 2) - 1; rows likewise (row 0 = top)
    ax, bx = 2.5 / (W / 2) - 1, 12.5 / (W / 2) - 1
    ay, by = 1 - 2.5 / (H / 2), 1 - 12.5 / (H / 2)
    clip = np.array([[ax, ay, 0, 1], [bx, ay, 0, 1], [bx, by, 0, 1], [ax, by, 0, 1]], np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]], np.int32)
    r = raster.rasterize(clip, faces, (H, W))
    t = np.asarray(r.tri_id)
    n0 = [(np.asarray(raster.rasterize(clip, faces[k:k + 1], (H, W)).tri_id) >= 0) for k in range(2)]
    assert not np.any(n0[0] & n0[1])  # the diagonal through pixel centres is covered once
    # 10 x 10 block of centres lies on/inside the closed square; half-open rule keeps 10 x 10
    assert (t >= 0).sum() == 100


def test_depth_order_and_ties():
    # two parallel quads; the nearer one wins regardless of submission order
    def quad(z, s):
        return [[-s, -s, z], [s, -s, z], [s, s, z], [-s, s, z]]

    world = np.array(quad(-0.5, 1.0) + quad(0.5, 0.5), np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3], [4, 5, 6], [4, 6, 7]], np.int32)
    view = camera.view_matrix([0, 0, 3], [0, 0, 0], [0, 1, 0])
    H, W = H0, W0
    clip = camera.to_clip(world, view, camera.perspective(60, W / H, 0.1, 10))
    for fs in (faces, faces[::-1].copy()):
        r = raster.rasterize(clip, fs, (H, W))
        tid = np.asarray(r.tri_id)
        assert np.asarray(fs)[tid[16, 20]].min() >= 4  # centre: the front quad
        assert np.asarray(fs)[tid[9, 20]].max() < 4  # outside the front quad: the back one
    # exact depth ties -> the larger id, deterministically
    dup = np.concatenate([faces[:2], faces[:2]])
    r = raster.rasterize(clip, dup, (H, W))
    assert set(np.unique(np.asarray(r.tri_id))) == {-1, 2, 3}


def test_interpolate_linear_function_exact_and_perspective_correct():
    # a tilted plane seen in perspective: interpolated world position must be exactly on the
    # pixel's view ray (perspective-correct), and a linear function of position must match
    world = np.array([[-1, -1, -1.5], [1.5, -1, 0.5], [0, 1.5, -0.5]], np.float32)
    faces = np.array([[0, 1, 2]], np.int32)
    pos, look = [0.2, 0.1, 3.0], [0, 0, 0]
    view = camera.view_matrix(pos, look, [0, 1, 0])
    H, W = H0, W0
    clip = camera.to_clip(world, view, camera.perspective(50, W / H, 0.5, 10))
    r = raster.rasterize(clip, faces, (H, W))
    m = np.asarray(r.tri_id) >= 0
    assert m.sum() > 100
    P = np.asarray(raster.interpolate(world, r, faces))
    _, dirs = camera.camera_rays(pos, look, [0, 1, 0], 50, H, W)
    v = P - np.asarray(pos, np.float32)
    cos = np.sum(v * dirs, -1) / np.linalg.norm(v, axis=-1)
    assert np.all(cos[m] > 1 - 1e-6)
    lin = world @ np.array([0.3, -2.0, 1.1], np.float32) + 0.7
    L = np.asarray(raster.interpolate(lin[:, None], r, faces))[..., 0]
    np.testing.assert_allclose(L[m], (P @ np.array([0.3, -2.0, 1.1]) + 0.7)[m], atol=1e-5)
    assert np.all(L[~m] == 0)
    # independent truth: each covered pixel's view ray meets the triangle's plane at X
    n = np.cross(world[1] - world[0], world[2] - world[0]).astype(np.float64)
    t = ((world[0] - np.asarray(pos)) @ n) / (dirs.astype(np.float64) @ n)
    X = np.asarray(pos) + t[..., None] * dirs
    truth = X @ np.array([0.3, -2.0, 1.1]) + 0.7
    err_persp = np.abs(L - truth)[m].max()
    # screen-space (non-perspective) interpolation: 2D barycentrics of the pixel centre among the
    # projected vertices (x/w, y/w), the same linear function interpolated with those
    c = np.asarray(clip, np.float64)
    ndc = c[:, :2] / c[:, 3:4]
    j, i = np.meshgrid(np.arange(W), np.arange(H))
    q = np.stack([(j + 0.5) / W * 2 - 1, 1 - (i + 0.5) / H * 2], -1)
    T = np.stack([ndc[0] - ndc[2], ndc[1] - ndc[2]], 1)  # (2, 2): columns = edges from vertex 2
    b01 = (q - ndc[2]) @ np.linalg.inv(T).T
    bs = np.concatenate([b01, 1 - b01.sum(-1, keepdims=True)], -1)
    err_screen = np.abs(bs @ lin.astype(np.float64) - truth)[m].max()
    # perspective-correct: within 1e-5 of the ray/plane truth (measured 5e-7); screen-space is off
    # by more than 0.1 (measured 0.56; the function spans 6.55 over the triangle), 10^4x the tolerance
    assert err_persp < 1e-5, err_persp
    assert err_screen > 0.1, err_screen


def test_sphere_silhouette_area():
    m = trimesh.creation.icosphere(subdivisions=3)
    V = np.asarray(m.vertices, np.float32)
    F = np.asarray(m.faces, np.int32)
    d, fov, H, W = 3.0, 45.0, H0, W0
    clip = camera.to_clip(V, camera.view_matrix([0, 0, d], [0, 0, 0], [0, 1, 0]),
                          camera.perspective(fov, W / H, 0.1, 10))
    r = raster.rasterize(clip, F, (H, W))
    # visible disc: angular radius asin(1/d); NDC radius tan(.)/tan(fov/2)
    rn = np.tan(np.arcsin(1 / d)) / np.tan(np.radians(fov / 2))
    expected = np.pi * (rn * H / 2) ** 2
    got = (np.asarray(r.tri_id) >= 0).sum()
    assert abs(got - expected) < 0.03 * expected  # icosphere is slightly inside the sphere


def test_depth_peeling_second_layer_of_sphere():
    m = trimesh.creation.icosphere(subdivisions=3)
    V = np.asarray(m.vertices, np.float32)
    F = np.asarray(m.faces, np.int32)
    view = camera.view_matrix([0, 0, 3], [0, 0, 0], [0, 1, 0])
    proj = camera.orthographic(1.5, 1.2, 0.5, 5.5)  # NDC z = (dist - 3) / 2.5
    clip = camera.to_clip(V, view, proj)
    H, W = H0, W0
    r1 = raster.rasterize(clip, F, (H, W))
    r2 = raster.rasterize(clip, F, (H, W), depth_floor=r1.depth)
    d1, d2 = np.asarray(r1.depth), np.asarray(r2.depth)
    inner = np.isfinite(d1)
    # second layer = back of the sphere: mirror of the front about z = 0 (NDC 3/2.5 - 1 = 0.2)
    mid = (3 - 0.5) / 2.5 - 1
    both = inner & np.isfinite(d2)
    assert both.sum() > 0.95 * inner.sum()
    np.testing.assert_allclose((d1 + d2)[both] / 2, mid, atol=0.02)
    assert np.all(d2[both] > d1[both])
    ids1, ids2 = np.asarray(r1.tri_id), np.asarray(r2.tri_id)
    n = np.asarray(m.face_normals)
    assert np.all(n[ids1[both], 2] > -0.05) and np.all(n[ids2[both], 2] < 0.05)
    np.testing.assert_array_equal(np.asarray(raster.rasterize_depth(clip, F, (H, W))), d1)
    layers = raster.depth_peel(clip, F, (H, W), max_layers=4)
    assert layers.shape[0] == 2  # a closed convex mesh has two layers
    np.testing.assert_array_equal(np.asarray(layers[1]), d2)


def test_cull():
    world = np.array([[-1, -1, 0], [1, -1, 0], [0, 1, 0]], np.float32)  # CCW seen from +z
    view = camera.view_matrix([0, 0, 3], [0, 0, 0], [0, 1, 0])
    clip = camera.to_clip(world, view, camera.perspective(60, W0 / H0, 0.1, 10))
    f = np.array([[0, 1, 2]], np.int32)
    res = (H0, W0)
    assert (np.asarray(raster.rasterize(clip, f, res, cull="back").tri_id) >= 0).any()
    assert not (np.asarray(raster.rasterize(clip, f, res, cull="front").tri_id) >= 0).any()
    assert not (np.asarray(raster.rasterize(clip, f[:, ::-1], res, cull="back").tri_id) >= 0).any()


def test_interpolate_grads_and_barycentric_grads():
    clip, faces = random_scene(3, n=4)
    r = raster.rasterize(clip, faces, (H0, W0))
    attr = jnp.asarray(np.random.default_rng(0).normal(size=(clip.shape[0], 3)), jnp.float32)
    check_grads(jax.jit(lambda a: raster.interpolate(a, r, faces)), (attr,), order=1, modes=["rev"],
                atol=1e-2, rtol=1e-2)

    def f(cl):
        rr = r._replace(bary=raster.barycentrics(cl, faces, r.tri_id))
        return raster.interpolate(attr, rr, faces)

    check_grads(jax.jit(f), (jnp.asarray(clip),), order=1, modes=["rev"], eps=1e-3, atol=5e-2, rtol=5e-2)


def _aa_sum(clip, faces, res, color_in=1.0):
    r = raster.rasterize(clip, faces, res)
    img = jnp.where((r.tri_id >= 0)[..., None], color_in, 0.0) * jnp.ones((1, 1, 3))
    return r, img


def test_antialias_gradient_matches_finite_difference():
    # flat white triangle on black: the AA image sum approximates the covered area (in px)
    H, W = H0, W0
    base = np.array([[-0.6, -0.5, 0.0, 1.0], [0.7, -0.3, 0.0, 1.0], [-0.1, 0.65, 0.0, 1.0]], np.float32)
    faces = np.array([[0, 1, 2]], np.int32)
    topo = raster.antialias_topology(faces)

    def aa_total(cl, r, img):
        return jnp.sum(raster.antialias(img, r, cl, faces, topo)[..., 0])

    r, img = _aa_sum(base, faces, (H, W))
    g = jax.grad(aa_total)(jnp.asarray(base), r, img)
    # analytic: d(area in px)/d(vertex 2 ndc x, y)
    P = (base[:, :2] + 1) * [W / 2, H / 2]

    def area(P):
        return 0.5 * abs((P[1, 0] - P[0, 0]) * (P[2, 1] - P[0, 1]) - (P[2, 0] - P[0, 0]) * (P[1, 1] - P[0, 1]))

    h = 1e-3
    for comp in (0, 1):
        Pp = P.copy()
        Pp[2, comp] += h
        da = (area(Pp) - area(P)) / h * [W / 2, H / 2][comp]  # per unit NDC
        # finite differences of the full pipeline (re-rasterized) with a step of ~0.4 px
        step = 0.025
        vals = []
        for sgn in (1, -1):
            cl = base.copy()
            cl[2, comp] += sgn * step
            rr, ii = _aa_sum(cl, faces, (H, W))
            vals.append(float(aa_total(jnp.asarray(cl), rr, ii)))
        fd = (vals[0] - vals[1]) / (2 * step)
        gv = float(g[2, comp])
        assert gv != 0.0
        assert np.sign(gv) == np.sign(da) == np.sign(fd)
        assert abs(gv - da) < 0.35 * abs(da)
        assert abs(gv - fd) < 0.35 * abs(fd)


def test_antialias_sphere_area_and_gradient_twice_the_area():
    m = trimesh.creation.icosphere(subdivisions=3)
    V = np.asarray(m.vertices, np.float32)
    F = np.asarray(m.faces, np.int32)
    view = camera.view_matrix([0, 0, 3], [0, 0, 0], [0, 1, 0])
    H, W = H0, W0
    proj = camera.perspective(45, W / H, 0.1, 10)
    topo = raster.antialias_topology(F)

    def total(Vw):
        cl = camera.to_clip(Vw, view, proj)
        return jnp.sum(raster.antialias(img, r, cl, F, topo)[..., 0])

    clip = camera.to_clip(V, view, proj)
    r = raster.rasterize(clip, F, (H, W))
    img = jnp.where((r.tri_id >= 0)[..., None], 1.0, 0.0) * jnp.ones((1, 1, 3))
    aa = float(total(jnp.asarray(V)))
    # AA sum approximates the true projected polygon area better than the hard pixel count
    hard = float(jnp.sum(img[..., 0]))
    proj_pts, _ = camera.project(V, view, proj, H, W)
    from scipy.spatial import ConvexHull

    true_area = ConvexHull(np.asarray(proj_pts)).volume
    assert abs(aa - true_area) <= abs(hard - true_area) + 0.5
    assert abs(aa - true_area) < 0.01 * true_area
    # scaling the sphere across the view axis (x, y by s; the camera looks down -z from the origin's
    # axis) scales its projection by exactly s, so the area by s^2: d area / d s at s = 1 is 2 * area.
    # (A uniform scale would also bring the silhouette nearer: 2.25 * area for this camera.)
    g = jax.grad(lambda s: total(jnp.asarray(V) * jnp.stack([s, s, 1.0])))(1.0)
    # the edge-sampled AA gradient comes out 2.3 % low here (1139 vs 1166 px): 5 % tolerance
    assert abs(float(g) - 2 * true_area) < 0.05 * 2 * true_area, (float(g), 2 * true_area)


def test_errors_and_downsample():
    with pytest.raises(LookdevError):
        raster.rasterize(np.zeros((3, 3), np.float32), np.zeros((1, 3), np.int32), (H0, W0))
    with pytest.raises(LookdevError):
        raster.rasterize(np.zeros((3, 4), np.float32), np.array([[0, 1, 5]]), (H0, W0))
    with pytest.raises(LookdevError):
        jax.jit(lambda c: raster.rasterize(c, np.array([[0, 1, 2]]), (H0, W0)).depth)(jnp.zeros((3, 4)))
    img = jnp.arange(16.0).reshape(4, 4, 1)
    np.testing.assert_allclose(np.asarray(raster.downsample(img, 2))[..., 0], [[2.5, 4.5], [10.5, 12.5]])
    empty = raster.rasterize(np.zeros((0, 4), np.float32), np.zeros((0, 3), np.int32), (H0, W0))
    assert np.all(np.asarray(empty.tri_id) == -1) and np.all(np.isinf(np.asarray(empty.depth)))

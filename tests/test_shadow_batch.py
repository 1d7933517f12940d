"""shadows.visibility_batch: many (map, point set) tests in one kernel call per map shape.

The batched lookup must give every test what that map alone gives (one map per call, as the
lookup ran before the batch), whatever the mix of map types, index sets and chunking, and
the physics must hold through it: a point in a ball's umbra reads 0, a point far outside 1."""
from __future__ import annotations

import dataclasses
from types import SimpleNamespace as NS

import numpy as np
import trimesh

from lookdev.geometry import lights, scene as sc, shadows


def _scene():
    m = trimesh.creation.icosphere(subdivisions=3, radius=3.0)
    vb, fb = np.asarray(m.vertices) + [0.0, 8.0, 0.0], np.asarray(m.faces)
    vp = np.array([[-200, 0, -200], [200, 0, -200], [200, 0, 200], [-200, 0, 200]], np.float32)
    fp = np.array([[0, 2, 1], [0, 3, 2]], np.int32)
    # a small closed ball over a big open board: focus maps (shadows.Focused) are made
    return sc.scene_from_arrays([("board", vp, fp), ("ball", vb, fb)], closed=[False, True])


def test_batch_equals_one_map_at_a_time_and_keeps_the_umbra(monkeypatch):
    S = _scene()
    q = lights.Quality(shadow_res=512, area_samples=2, dome_dirs=8, dome_res=48, pcf=3)
    point = lights.light_shadows(NS(kind="point", position=(0, 15, 0), color=(1, 1, 1), intensity=1.0), S, q).maps[0]
    sun = lights.light_shadows(NS(kind="distant", direction=(0.0, -1.0, 0.0), color=(1, 1, 1), intensity=1.0), S, q).maps[0]
    dome = lights.light_shadows(NS(kind="dome", color=(1, 1, 1), intensity=1.0), S, q).maps
    assert isinstance(point, shadows.Focused) and point.wide.cube        # cube map behind a focus map
    assert isinstance(sun, shadows.Focused) and isinstance(sun.wide, shadows.ShadowMap)
    rng = np.random.default_rng(0)
    xz = rng.uniform(-60, 60, (3000, 2))
    p = np.stack([xz[:, 0], np.zeros(len(xz)), xz[:, 1]], 1)
    n = np.tile([0.0, 1.0, 0.0], (len(p), 1))
    maps = [point, sun, sun.near, point.wide, *dome]
    tests = [(m, np.sort(rng.choice(len(p), size=int(rng.integers(0, len(p))), replace=False))) for m in maps]
    tests.append((sun, np.array([], np.int64)))                             # an empty test
    tests.append((point, np.array([5, 5, 7])))                             # a repeated point
    monkeypatch.setattr(shadows, "_VIS_CHUNK", 1500)                       # several chunks per shape
    batched = shadows.visibility_batch(tests, p, n)
    monkeypatch.undo()
    for (m, idx), got in zip(tests, batched):
        alone = shadows.visibility_batch([(m, idx)], p, n)[0]
        assert got.shape == (len(idx),) and got.dtype == np.float32
        np.testing.assert_allclose(got, alone, rtol=0, atol=1e-5)   # float32 rounding of another shape
    # physics through the batch: under the ball (r 3 at height 8) the point light at height 15
    # and the sun cast an umbra around the origin; far away both see the light
    r = np.hypot(p[:, 0], p[:, 2])
    for k in (0, 1):
        idx = tests[k][1]
        v = batched[k]
        assert np.all(v[r[idx] < 1.0] == 0.0) and np.all(v[r[idx] > 20.0] == 1.0)
    # the sample maps of one light are one kernel shape: one group, 8 maps x 3000 points in calls
    # of one chunk shape (the last padded: one compiled kernel per map stack)
    calls = []
    real = shadows._pcf_stored   # each kernel call, traced or read from the exported-program cache
    monkeypatch.setattr(shadows, "_pcf_stored", lambda args, *a: calls.append(args[3].shape) or real(args, *a))
    shadows.visibility_batch([(m, np.arange(len(p))) for m in dome], p, n, pcf=2)
    assert calls == [(shadows._VIS_CHUNK,)] * 2, calls
    # a small stack pads to a power of two instead (2 maps x 1000 points -> 2048)
    calls.clear()
    shadows.visibility_batch([(m, np.arange(1000)) for m in dome[:2]], p, n, pcf=2)
    assert calls == [(2048,)], calls


def test_small_map_stacks_share_one_kernel_shape(monkeypatch):
    """Stacks of 3 and of 9 maps of 256^2 pad to the same 16 maps (one compiled kernel, issue 14),
    a stack of 1024^2 maps is not padded past its power of two (4 MB texels at most), and the
    padding never changes a visibility: every test reads what its map gives alone."""
    S = _scene()
    q = lights.Quality(shadow_res=256, area_samples=2, dome_dirs=8, dome_res=48, pcf=3)
    # nine suns around the zenith: each one's wide orthographic map, 256^2
    dome = [lights.light_shadows(NS(kind="distant", direction=(0.3 * np.cos(a), -1.0, 0.3 * np.sin(a)), color=(1, 1, 1),
                                    intensity=1.0), S, q).maps[0].wide for a in np.linspace(0, 2 * np.pi, 9, endpoint=False)]
    assert all(isinstance(m, shadows.ShadowMap) for m in dome) and {m.res for m in dome} == {256}
    rng = np.random.default_rng(1)
    p = np.stack([rng.uniform(-30, 30, 500), np.zeros(500), rng.uniform(-30, 30, 500)], 1)
    n = np.tile([0.0, 1.0, 0.0], (len(p), 1))
    stacks = []
    real = shadows._pcf_stored
    monkeypatch.setattr(shadows, "_pcf_stored", lambda args, *a: stacks.append(args[0].shape) or real(args, *a))
    few = shadows.visibility_batch([(m, np.arange(len(p))) for m in dome[:3]], p, n)
    more = shadows.visibility_batch([(m, np.arange(len(p))) for m in dome], p, n)
    assert stacks == [(16, 256, 256), (16, 256, 256)], stacks
    for got in (few, more[:3]):
        for m, v in zip(dome, got):
            alone = real((np.asarray(m.depth)[None], np.asarray(m.view, np.float32)[None],
                          np.asarray([[m.l, m.r, m.b, m.t, m.far]], np.float32),
                          np.zeros(len(p), np.int32), p.astype(np.float32), n.astype(np.float32)),
                         m.kind == "persp", 3)
            np.testing.assert_allclose(v, np.asarray(alone), rtol=0, atol=1e-5)   # float32 rounding of another shape
    assert more[0].max() == 1.0 and more[0].mean() > 0.3   # the suns light the board: not a stack of empty maps
    big = dataclasses.replace(dome[0], depth=np.zeros((1024, 1024), np.float32))
    stacks.clear()
    shadows.visibility_batch([(big, np.arange(10))], p, n)
    assert stacks == [(1, 1024, 1024)], stacks

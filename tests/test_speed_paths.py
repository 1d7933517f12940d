"""Speed paths that must not change results (issue #14): the rasterizer's windowed passes."""
import numpy as np
import trimesh

from lookdev.geometry import camera, raster


def _clip(H, W):
    m = trimesh.creation.icosphere(3, radius=10.0)
    view, proj = camera.camera_matrices([0.0, 3.0, 40.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0], 40.0, H, W, 20.0, 60.0)
    return camera.to_clip(np.asarray(m.vertices, np.float32), view, proj), np.asarray(m.faces, np.int32)


def test_windowed_raster_is_the_one_kernel_raster_with_one_shape_per_class(monkeypatch):
    H = W = 128
    clip, faces = _clip(H, W)
    one = raster.rasterize(clip, faces, (H, W))
    # small windows: tile classes split into several launches of unequal natural sizes
    monkeypatch.setattr(raster, "_WINDOW", 3000)
    shapes = {}
    real = raster._pass1

    def pass1(table, meta, items, *a, k, **kw):   # records the launch shapes, runs the real kernel
        shapes.setdefault(k, set()).add(items.shape)
        return real(table, meta, items, *a, k=k, **kw)

    monkeypatch.setattr(raster, "_pass1", pass1)
    win = raster.rasterize(clip, faces, (H, W))
    np.testing.assert_array_equal(np.asarray(win.tri_id), np.asarray(one.tri_id))
    np.testing.assert_array_equal(np.asarray(win.depth), np.asarray(one.depth))
    np.testing.assert_array_equal(np.asarray(win.bary), np.asarray(one.bary))
    assert int((np.asarray(one.tri_id) >= 0).sum()) > 4000
    assert sum(len(v) for v in shapes.values()) >= 2                  # the windowed path ran
    # equal windows per class pad to one bucket: one compiled program per tile class
    assert all(len(v) == 1 for v in shapes.values()), shapes

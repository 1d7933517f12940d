"""Raster plans (issue 14): views rasterized with ``min_items`` = the elementwise maximum of their
``raster.tile_items`` run one compiled raster program, and give the very Raster they give alone;
a fit's statics plan the camera and Gummi light views they share (``shading.raster_plan``)."""
from __future__ import annotations

import numpy as np
import trimesh

from lookdev import shading
from lookdev.geometry import camera, raster
from lookdev.io.packet import load_packet
from lookdev.geometry.scene import build_scene
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _views():
    """An icosphere seen from near and from far at 96^2: the near view's triangles are larger, so
    its work items fall in other tile classes' buckets."""
    m = trimesh.creation.icosphere(subdivisions=3)
    V, F = np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int32)
    proj = camera.perspective(45.0, 1.0, 0.1, 20.0)
    return F, [camera.to_clip(V, camera.view_matrix([0.0, 0.3, d], [0, 0, 0], [0, 1, 0]), proj) for d in (2.6, 9.0)]


def test_planned_views_share_one_program_and_give_the_same_rasters(monkeypatch):
    F, clips = _views()
    own = [raster.tile_items(c, F, (96, 96)) for c in clips]
    assert own[0] != own[1], own            # the case a plan is for: two programs without it
    plan = tuple(int(m) for m in np.max(own, axis=0))
    sizes = []
    real = raster._raster_one_stored
    monkeypatch.setattr(raster, "_raster_one_stored", lambda args, s, *a: sizes.append(s) or real(args, s, *a))
    alone = [raster.rasterize(c, F, (96, 96)) for c in clips]
    assert sizes == own                      # tile_items is what rasterize launches
    sizes.clear()
    planned = [raster.rasterize(c, F, (96, 96), min_items=plan) for c in clips]
    assert sizes == [plan, plan]
    for a, b in zip(alone, planned):
        np.testing.assert_array_equal(np.asarray(a.tri_id), np.asarray(b.tri_id))
        np.testing.assert_array_equal(np.asarray(a.depth), np.asarray(b.depth))
        np.testing.assert_array_equal(np.asarray(a.bary), np.asarray(b.bary))
    assert (np.asarray(alone[0].tri_id) >= 0).mean() > 4 * (np.asarray(alone[1].tri_id) >= 0).mean()


def test_potato_spheres_views_are_planned_to_one_program_per_size():
    """potato-sphere's four photos at the images' 2x2 supersampling (320^2 camera views) and their
    Gummi lights' 128^2 thickness-map views: the camera views' own tile items fall in two buckets
    (two programs without the plan; the lights' fall in one since raster._rebalance, two before);
    at each size the plan is the views' elementwise maximum."""
    from lookdev.shading import gummi, static

    pk = load_packet(ROOT / "references" / "potato-sphere")
    scene = build_scene(pk)
    views = [(ph, 2) for ph in pk.photos]
    plan = shading.raster_plan(scene, views, 1.0, gummi_res=128)
    assert sorted(plan) == [(128, 128), (320, 320)]
    cams = {raster.tile_items(*static._camera_clip(scene, ph.camera, 320, 320)[:2], (320, 320)) for ph in pk.photos}
    lights = set()
    for ph in pk.photos:
        for L in static._gummi_lights(static.photo_lights(ph)):
            frame, V, F = gummi.light_view(L, scene, 128)
            lights.add(raster.tile_items(frame.clip(V), F, (128, 128)))
    assert len(cams) == 2, cams
    for size, own in (((320, 320), cams), ((128, 128), lights)):
        assert tuple(np.max(list(own), axis=0)) == plan[size]
    assert shading.raster_plan(scene, views[:1], 1.0) == {}     # one camera view, no Gummi: nothing to share

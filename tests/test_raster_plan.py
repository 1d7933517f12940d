"""Raster plans (issue 14): views rasterized with ``min_items`` = the elementwise maximum of their
``raster.tile_items`` run one compiled raster program, and give the very Raster they give alone;
a fit's statics plan the camera and Gummi light views they share (``shading.raster_plan``)."""
from __future__ import annotations

import numpy as np
import pytest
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


def test_a_fits_level_plans_its_coverage_views_and_both_its_builds_as_one():
    """chicken-slab's one-level draft fit: its fit photos' residual statics (one sample per pixel,
    160^2) and the shifted 160^2 views of their "fully covered" mask (``shading.coverage_views``)
    are built first, the holdout's and the images' statics (320^2) beside the solve; both builds
    raster the photos' Gummi light maps at 128^2. ``fitter.level_views`` of both builds, planned
    together, give each size one program: the shifted views alone fall in a bucket of their own,
    and the two builds' light views planned apart in two."""
    from lookdev.fitting import fitter
    from lookdev.io.preset import load_preset
    from lookdev.shading import gummi, static

    pk = load_packet(ROOT / "references" / "chicken-slab")
    scene = build_scene(pk)
    settings = fitter.level_settings("draft", True)
    presets = {"chicken": load_preset(ROOT / "materials" / "generic.toml")}
    fits = [ph for ph in pk.photos if ph.role == "fit"]
    views = fitter.level_views(fits, settings, 1, images=False) + fitter.level_views(pk.photos, settings)
    assert sum(len(v) == 3 for v in views) == 4 * len(fits)   # ss 2: four shifted views a fit photo
    plan = fitter.level_plan(scene, views, presets, settings, 1.0)
    assert sorted(plan) == [(128, 128), (160, 160), (320, 320)]

    def items(ph, size, shift=(0.0, 0.0)):
        return raster.tile_items(*static._camera_clip(scene, ph.camera, *size, shift)[:2], size)

    residual = {items(ph, (160, 160)) for ph in fits}
    shifted = {items(ph, (160, 160), v[2]) for ph in fits for v in shading.coverage_views(ph, 2)}
    # unplanned, a shifted view runs at its own sizes: another program than the residual's plan
    assert shifted - {tuple(np.max(list(residual), axis=0))}   # measured: (8192, 8192, 512, 512)
    assert tuple(np.max(list(residual | shifted), axis=0)) == plan[(160, 160)]
    lights = {}
    for ph in pk.photos:
        for L in static._gummi_lights(static.photo_lights(ph)):
            frame, V, F = gummi.light_view(L, scene, settings.gummi_res)
            lights[(ph.name, id(L))] = raster.tile_items(frame.clip(V), F, (128, 128))
    assert tuple(np.max(list(lights.values()), axis=0)) == plan[(128, 128)]


@pytest.mark.parametrize("packet", ["chicken-slab", "soymilk-jelly"])
def test_a_fits_first_level_runs_one_raster_program_per_size(monkeypatch, packet):
    """The builds ``fitter.fit`` runs for a one-level fit's first level, the fit photos' now and
    the rest beside the solve: every raster call of one size runs at the same work-item sizes, one
    compiled program each. Before the shared plan: chicken-slab two at 160^2 (the shifted coverage
    views'), soymilk-jelly two at 128^2 (each build planned its own Gummi light maps)."""
    from lookdev.fitting import fitter

    plan = fitter.plan_fit(ROOT / "references" / packet, ROOT / "materials" / "generic.toml")
    seen: dict = {}
    real = raster._raster_one_stored

    def recorded(args, sizes, H, W, with_bary):   # the real raster, its sizes noted
        seen.setdefault((H, W), set()).add(sizes)
        return real(args, sizes, H, W, with_bary)

    monkeypatch.setattr(raster, "_raster_one_stored", recorded)
    levels0, pending, items = fitter.build_level0(plan.packet, plan, "draft", fitter.RESIDUAL_SS)
    assert pending is not None and len(pending.levels.result()) == len(plan.packet.photos)
    assert sorted(seen) == [(128, 128), (160, 160), (320, 320)]
    assert {size: sizes for size, sizes in seen.items()} == {size: {items[size]} for size in seen}

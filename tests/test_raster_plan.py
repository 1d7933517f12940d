"""Raster plans (issue 14): views rasterized with ``min_items`` = the elementwise maximum of their
``raster.tile_items`` run one compiled raster program, and give the very Raster they give alone;
with a ``raster.Plan`` (those items and a key buffer as large as the largest view) views of
different sizes share one program too. A fit's statics plan all their camera and Gummi light
views as one (``shading.raster_plan``)."""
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


def _recording(monkeypatch):
    """{(buffer H, W): {work-item sizes}} of every raster program run from now on (the real raster)."""
    seen: dict = {}
    real = raster._raster_one_stored

    def recorded(args, sizes, H, W, with_bary):
        seen.setdefault((H, W), set()).add(sizes)
        return real(args, sizes, H, W, with_bary)

    monkeypatch.setattr(raster, "_raster_one_stored", recorded)
    return seen


def test_views_of_different_sizes_share_one_program_through_a_plan(monkeypatch):
    """The near view at 96^2 and the far one at 64 x 80, each alone and through one Plan (their items'
    maximum, a 96^2 key buffer), then a second depth layer of each (a depth floor): one raster
    program for all four planned calls, and the Rasters alone's bit for bit (ids, barycentrics at
    each view's own pixel centres, depths)."""
    F, clips = _views()
    sizes = [(96, 96), (64, 80)]
    own = [raster.tile_items(c, F, s) for c, s in zip(clips, sizes)]
    plan = raster.Plan(tuple(int(m) for m in np.max(own, axis=0)), (96, 96))
    alone = [raster.rasterize(c, F, s) for c, s in zip(clips, sizes)]
    alone += [raster.rasterize(c, F, s, depth_floor=np.asarray(a.depth)) for c, s, a in zip(clips, sizes, alone)]
    seen = _recording(monkeypatch)
    planned = [raster.rasterize(c, F, s, min_items=plan) for c, s in zip(clips, sizes)]
    planned += [raster.rasterize(c, F, s, depth_floor=np.asarray(a.depth), min_items=plan)
                for c, s, a in zip(clips, sizes, alone)]
    assert seen == {(96, 96): {plan.items}}
    for a, b in zip(alone, planned):
        assert np.asarray(b.tri_id).shape == np.asarray(a.tri_id).shape
        np.testing.assert_array_equal(np.asarray(a.tri_id), np.asarray(b.tri_id))
        np.testing.assert_array_equal(np.asarray(a.depth), np.asarray(b.depth))
        np.testing.assert_array_equal(np.asarray(a.bary), np.asarray(b.bary))
    assert (np.asarray(alone[3].tri_id) >= 0).any()    # the far sphere's back layer
    with pytest.raises(raster.LookdevError, match="smaller than the view"):
        raster.rasterize(clips[0], F, (96, 96), min_items=raster.Plan(plan.items, (64, 96)))


def test_potato_spheres_views_are_planned_to_one_program():
    """potato-sphere's four photos at the images' 2x2 supersampling (320^2 camera views) and their
    Gummi lights' 128^2 thickness-map views: the camera views' own tile items fall in two buckets
    (two programs without a plan; the lights' in one since raster._rebalance, two before), and the
    two sizes were two programs more; the plan is one Plan for both sizes, every view's
    elementwise maximum in a 320^2 buffer."""
    from lookdev.shading import gummi, static

    pk = load_packet(ROOT / "references" / "potato-sphere")
    scene = build_scene(pk)
    views = [(ph, 2) for ph in pk.photos]
    plan = shading.raster_plan(scene, views, 1.0, gummi_res=128)
    assert sorted(plan) == [(128, 128), (320, 320)] and plan[(128, 128)] is plan[(320, 320)]
    cams = {raster.tile_items(*static._camera_clip(scene, ph.camera, 320, 320)[:2], (320, 320)) for ph in pk.photos}
    lights = set()
    for ph in pk.photos:
        for L in static._gummi_lights(static.photo_lights(ph)):
            frame, V, F = gummi.light_view(L, scene, 128)
            lights.add(raster.tile_items(frame.clip(V), F, (128, 128)))
    assert len(cams) == 2, cams
    assert plan[(320, 320)] == raster.Plan(tuple(np.max(list(cams | lights), axis=0)), (320, 320))
    assert shading.raster_plan(scene, views[:1], 1.0) == {}     # one camera view, no Gummi: nothing to share


def test_a_fits_level_plans_its_coverage_views_and_both_its_builds_as_one():
    """chicken-slab's one-level draft fit: its fit photos' residual statics (one sample per pixel,
    160^2) and the shifted 160^2 views of their "fully covered" mask (``shading.coverage_views``)
    are built first, the holdout's and the images' statics (320^2) beside the solve; both builds
    raster the photos' Gummi light maps at 128^2. ``fitter.level_views`` of both builds, planned
    together, give one Plan for every size: the shifted views alone fall in a bucket of their
    own, and the two builds' light views planned apart in two."""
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
    assert sorted(plan) == [(128, 128), (160, 160), (320, 320)] and len({id(p) for p in plan.values()}) == 1
    shared = plan[(320, 320)]
    assert shared.size == (320, 320)

    def items(ph, size, shift=(0.0, 0.0)):
        return raster.tile_items(*static._camera_clip(scene, ph.camera, *size, shift)[:2], size)

    residual = {items(ph, (160, 160)) for ph in fits}
    shifted = {items(ph, (160, 160), v[2]) for ph in fits for v in shading.coverage_views(ph, 2)}
    # unplanned, a shifted view runs at its own sizes: another program than the residual's plan
    assert shifted - {tuple(np.max(list(residual), axis=0))}   # measured: (8192, 8192, 512, 512)
    images = {items(ph, (320, 320)) for ph in pk.photos}
    lights = {}
    for ph in pk.photos:
        for L in static._gummi_lights(static.photo_lights(ph)):
            frame, V, F = gummi.light_view(L, scene, settings.gummi_res)
            lights[(ph.name, id(L))] = raster.tile_items(frame.clip(V), F, (128, 128))
    assert tuple(np.max(list(residual | shifted | images | set(lights.values())), axis=0)) == shared.items


@pytest.mark.parametrize("packet", ["chicken-slab", "soymilk-jelly"])
def test_a_fits_first_level_runs_one_raster_program(monkeypatch, packet):
    """The builds ``fitter.fit`` runs for a one-level fit's first level, the fit photos' now and
    the rest beside the solve: every raster call, at 160^2, 320^2 or 128^2, runs one program (a
    320^2 key buffer, the same work-item sizes). Before the shared Plan: one program per size (three);
    before the level's one plan, chicken-slab two at 160^2 (the shifted coverage views'),
    soymilk-jelly two at 128^2 (each build planned its own Gummi light maps)."""
    from lookdev.fitting import fitter

    plan = fitter.plan_fit(ROOT / "references" / packet, ROOT / "materials" / "generic.toml")
    seen = _recording(monkeypatch)
    levels0, pending, items = fitter.build_level0(plan.packet, plan, "draft", fitter.RESIDUAL_SS)
    assert pending is not None and len(pending.levels.result()) == len(plan.packet.photos)
    assert sorted(items) == [(128, 128), (160, 160), (320, 320)]
    assert seen == {(320, 320): {items[(320, 320)].items}}

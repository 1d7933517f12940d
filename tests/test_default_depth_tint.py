"""The default fit's view-depth tint (issue #13, extension 2; ``unknowns.depth_start``).

A default fit adds ``[depth_tint]`` where the start preset has none, with ``distance`` tied to
the food's size (``DEPTH_REACH`` times its smallest bounding-box extent) and ``color`` bounded
to 1/e, so no channel's reach exceeds that distance. The rule is there so the term cannot act as
a colour change over a body as thick as the object (README "Fit quality": unbounded, the
potato-sphere fit did, and its backlit holdout got worse). Checked on a rendered ball: at the
most see-through the fit can reach, only a rim of the picture changes; with the unbounded
colour the potato fit took, most of the ball does.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh

from lookdev import shading
from lookdev.extras.synth import SynthObject, SynthPhoto, write_packet
from lookdev.fitting import unknowns
from lookdev.fitting.fitter import make_unknowns, plan_fit
from lookdev.io.errors import LookdevError
from lookdev.io.packet import load_packet
from lookdev.io.preset import load_preset, preset_from_dict, with_values
from lookdev.tools.metrics import delta_e2000
from lookdev.tools.rendering import RenderCache

from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
GENERIC = ROOT / "materials" / "generic.toml"
RADIUS = 15.0   # the potato-sphere reference's size: a 30 mm ball
CAM = {"position": [0.0, 0.0, 110.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 18.0}
LIGHTS = [{"kind": "rect", "position": [40.0, 40.0, 60.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
           "size": [40.0, 40.0], "color": [1.0, 1.0, 1.0], "intensity": 2.0},
          {"kind": "dome", "color": [0.2, 0.5, 1.0], "intensity": 0.5}]
# the unbounded potato-sphere fit with --params +depth_tint (README "Fit quality"): amount, color
POTATO_UNBOUNDED = {"depth_tint.amount": 0.25, "depth_tint.distance": 2.0, "depth_tint.color": (0.782, 0.982, 0.881)}


@pytest.fixture(scope="module")
def ball(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ball")
    mesh = trimesh.creation.icosphere(subdivisions=4, radius=RADIUS)
    return load_packet(write_packet(tmp / "ball", "ball", [SynthObject("ball", mesh, "food")],
                                    [SynthPhoto("p", CAM, LIGHTS, size=(64, 64))]))


def test_default_fit_adds_a_bounded_depth_tint(ball):
    plan = plan_fit(ball, GENERIC)
    assert {"depth_tint.amount", "depth_tint.color"} <= set(plan.keys)
    assert "depth_tint.distance" not in plan.keys           # the reference length, never fitted
    assert plan.extensions["depth_tint"] == {"food": "unknowns.depth_start"}
    w = plan.work["food"].values
    assert w["depth_tint.distance"] == pytest.approx(unknowns.DEPTH_REACH * 2 * RADIUS, rel=1e-3)
    unk = make_unknowns(plan, {"food"})
    his = [v.hi for v in unk.vars if v.key == "depth_tint.color"]
    assert his == pytest.approx([math.exp(-1.0)] * 3)
    # a start preset's own [depth_tint] is fitted from its values within the key's full range
    own = with_values(load_preset(GENERIC), {"depth_tint.amount": 0.5, "depth_tint.distance": 2.0,
                                             "depth_tint.color": (0.6, 0.4, 0.3)})
    p2 = plan_fit(ball, own)
    assert p2.extensions["depth_tint"] == {"food": "start preset"}
    assert [v.hi for v in make_unknowns(p2, {"food"}).vars if v.key == "depth_tint.color"] == [1.0] * 3
    # --depth-reach free: amount held at 1 (not fitted), the colour over the key's whole range from the
    # same start; a bad choice names the flag
    assert plan.extensions["depth_reach"] == "bounded"
    free = plan_fit(ball, GENERIC, depth_reach="free")
    assert free.extensions["depth_reach"] == "free"
    assert "depth_tint.amount" not in free.keys and "depth_tint.color" in free.keys
    fw = free.work["food"].values
    assert fw["depth_tint.amount"] == 1.0 and fw["depth_tint.distance"] == w["depth_tint.distance"]
    assert np.array_equal(fw["depth_tint.color"], w["depth_tint.color"])
    assert [v.hi for v in make_unknowns(free, {"food"}).vars if v.key == "depth_tint.color"] == [1.0] * 3
    with pytest.raises(LookdevError, match="bounded, free") as e:
        plan_fit(ball, GENERIC, depth_reach="far")
    assert e.value.key == "--depth-reach"
    # --params (explicit keys) and depth_tint=False leave it out: the preset renders without the term
    for p in (plan_fit(ball, GENERIC, params="diffuse.color"), plan_fit(ball, GENERIC, depth_tint=False)):
        assert not any(k.startswith("depth_tint.") for k in p.keys) and "depth_tint" not in p.work["food"].sections


TINY = shading.RenderSettings(ss=1, grid=20, surface_samples=1500, gummi_res=64, gummi_layers=4,
                              lights=shading.Quality.draft())


def _changed_share(pk, values) -> float:
    """Share of the ball's covered pixels whose colour the term moves by more than 1 CIEDE2000
    (the same static data, the term built; without the section it is off: amount 0)."""
    from lookdev.shading.background import behind, composite, dome_radiance
    from lookdev.shading.static import DEPTH

    base = preset_from_dict({"format": "lookdev-material/1", "name": "food", "diffuse": {"color": [0.6, 0.5, 0.4]}})
    on_p = with_values(base, values)
    st = shading.build_static(pk, RenderCache().scene(pk), pk.photos[0], {"food": on_p}, TINY,
                              terms=shading.used_terms({"food": on_p}) | {DEPTH})
    cov = np.asarray(shading.coverage(st))
    bg = behind(cov, dome_radiance(pk.photos[0]))
    pic = [np.asarray(composite(shading.shade_jit(shading.preset_params({"food": p}, st, pk.units), st), bg))
           for p in (base, on_p)]
    return float((delta_e2000(pic[0], pic[1])[cov >= 0.999] > 1.0).mean())


def test_the_bound_keeps_the_tint_on_the_rim(ball):
    """At the fit's bounds (amount 1, every channel at 1/e per distance) the tint reaches only the
    ball's rim; the unbounded potato fit changed most of the ball (a whole-body colour change)."""
    plan = plan_fit(ball, GENERIC)
    unk = make_unknowns(plan, {"food"})
    hi = tuple(v.hi for v in unk.vars if v.key == "depth_tint.color")
    amount_hi = max(v.hi for v in unk.vars if v.key == "depth_tint.amount")
    edge = {"depth_tint.amount": amount_hi, "depth_tint.distance": plan.work["food"].values["depth_tint.distance"],
            "depth_tint.color": hi}
    bounded, unbounded = _changed_share(ball, edge), _changed_share(ball, POTATO_UNBOUNDED)
    # measured (64 px ball, 30 mm): bounded 0.10, unbounded 0.96
    assert 0.01 < bounded < 0.3, bounded     # it does act, on the rim
    assert unbounded > 0.7, unbounded


# ---------------------------------------------------------------- against a path-traced milk-like

JELLY = ROOT / "references" / "soymilk-jelly"
JELLY_FIT = ROOT / "materials" / "lobes" / "soymilk-depth-tint.toml"   # the default fit, full resolution
# measured (draft quality, full 160 px, this test): see the assertions
RIM_MARGIN = 0.7   # measured: outer 3 px 5.69 -> 4.62, whole mask 3.09 -> 2.92


def _without_depth_tint(preset):
    import dataclasses

    from lookdev.io.preset import PARAMS

    vals = dict(preset.values)
    vals.update({p.key: p.off for p in PARAMS if p.section == "depth_tint"})
    return dataclasses.replace(preset, values=vals, sections=preset.sections - {"depth_tint"})


def test_default_fit_draws_the_see_through_rim_of_the_path_traced_jelly():
    """The held-out photo of references/soymilk-jelly (a milk-like gel path traced by Mitsuba 3,
    index-matched: at the silhouette the view crosses little medium and the dome shows through):
    the default fit's preset, its [depth_tint] on, against the same preset with the term
    switched off. The outer 3 px of the mask must improve by RIM_MARGIN, the whole mask too."""
    from scipy.ndimage import binary_erosion

    from lookdev.io.packet import load_photo_and_mask
    from lookdev.tools.rendering import render

    pk = load_packet(JELLY)
    (ph,) = [p for p in pk.photos if p.role == "holdout"]
    photo, mask = load_photo_and_mask(pk, ph)
    rim = mask & ~binary_erosion(mask, np.ones((3, 3), bool), iterations=3)
    fitted = load_preset(JELLY_FIT)
    assert "depth_tint" in fitted.sections
    cache = RenderCache()
    err = {}
    for name, p in (("on", fitted), ("off", _without_depth_tint(fitted))):
        de = delta_e2000(photo, render(pk, ph.name, {"jelly": p}, quality="draft",
                                       cache=cache).picture())
        err[name] = (float(de[rim].mean()), float(de[mask].mean()))
    print(err)
    assert err["on"][0] < err["off"][0] - RIM_MARGIN, err
    assert err["on"][1] < err["off"][1], err


# ---------------------------------------------------------------- the free reach, against the path-traced chicken

SLAB = ROOT / "references" / "chicken-slab"
SLAB_BOUNDED = ROOT / "materials" / "lobes" / "chicken-depth-tint.toml"   # the default fit, full resolution
SLAB_FREE = ROOT / "materials" / "lobes" / "chicken-free-reach.toml"      # the same with --depth-reach free
# measured (draft quality, full 160 px, this test): whole mask 4.37 -> 3.75, outer 4 px 9.04 -> 4.86
FREE_MARGIN = 0.4


def test_free_reach_draws_the_see_through_chicken_slab():
    """The held-out top-key photo of references/chicken-slab (Jensen's Chicken1, red mean free path
    6 mm in a 10 mm slab, index-matched: the dome shows through much of it): the fit with
    ``--depth-reach free`` (amount 1, the colour free) against the default (bounded) fit. The whole mask must improve by
    FREE_MARGIN and the outer 4 px (where the bound holds the default back) by more."""
    from scipy.ndimage import binary_erosion

    from lookdev.io.packet import load_photo_and_mask
    from lookdev.tools.rendering import render

    pk = load_packet(SLAB)
    (ph,) = [p for p in pk.photos if p.role == "holdout"]
    photo, mask = load_photo_and_mask(pk, ph)
    rim = mask & ~binary_erosion(mask, np.ones((3, 3), bool), iterations=4)
    cache = RenderCache()
    err = {}
    for name, f in (("bounded", SLAB_BOUNDED), ("free", SLAB_FREE)):
        p = load_preset(f)
        assert "depth_tint" in p.sections
        de = delta_e2000(photo, render(pk, ph.name, {"chicken": p}, quality="draft", cache=cache).picture())
        err[name] = (float(de[rim].mean()), float(de[mask].mean()))
    print(err)
    assert err["free"][1] < err["bounded"][1] - FREE_MARGIN, err
    assert err["bounded"][0] - err["free"][0] > err["bounded"][1] - err["free"][1], err


# ---------------------------------------------------------------- --depth-reach auto: the rule and the fit

def _rows(fit: dict, hold: float = 3.0) -> list[dict]:
    return [{"name": n, "role": "fit", "delta_e2000_mean_after": v} for n, v in fit.items()] + \
        [{"name": "h", "role": "holdout", "delta_e2000_mean_after": hold}]


def test_choose_reach_keeps_free_only_where_no_fit_photo_gets_worse():
    from lookdev.fitting.fitter import choose_reach

    b = _rows({"a": 2.0, "b": 3.0})
    # better on both fit photos: free, whatever the holdout does (it is never looked at)
    assert choose_reach(b, _rows({"a": 1.9, "b": 2.5}, hold=9.0))[0] == "free"
    # potato-sphere's case: one fit photo better, one worse -> bounded, and the reason names it
    reach, why = choose_reach(b, _rows({"a": 2.11, "b": 2.0}, hold=1.0))
    assert reach == "bounded" and "a 2.000 -> 2.110" in why
    # no gain at all, or a NaN error, keeps the default
    assert choose_reach(b, _rows({"a": 2.0, "b": 3.0}))[0] == "bounded"
    assert choose_reach(b, _rows({"a": float("nan"), "b": 1.0}))[0] == "bounded"


def test_auto_reach_fits_both_and_writes_the_free_one_for_a_see_through_ball(tmp_path):
    """A ball rendered with a see-through tint (colour 0.75, 0.65, 0.55 at 3 mm) that the bounded
    reach (colour <= 1/e at 3 mm) cannot make: auto fits both, keeps the free one (its fit
    photo is better), and says so in fit.json; the written preset holds amount 1 (free)."""
    import json

    from lookdev.fitting import fit
    from lookdev.tools.rendering import render

    see = with_values(load_preset(GENERIC), {"depth_tint.amount": 1.0, "depth_tint.distance": 3.0,
                                             "depth_tint.color": (0.75, 0.65, 0.55)})
    mesh = trimesh.creation.icosphere(subdivisions=3, radius=RADIUS)
    photos = [SynthPhoto("p", CAM, LIGHTS, size=(48, 48))]
    folder = tmp_path / "see"
    write_packet(folder, "see", [SynthObject("ball", mesh, "food")], photos)
    photos[0].image = render(folder, "p", {"food": see}, quality="draft").picture()
    write_packet(folder, "see", [SynthObject("ball", mesh, "food")], photos)
    out = tmp_path / "fit"
    # the ball is generic.toml plus the tint: fit the tint only, so the free reach can make the photo
    # and the bounded one (colour <= 1/e) cannot
    res = fit(folder, GENERIC, params="depth_tint.color", depth_tint=True, max_steps=16, out=out, progress=False,
              depth_reach="auto")
    rep = json.loads((out / "fit.json").read_text())
    auto = rep["depth_reach_auto"]
    print(auto)
    assert set(auto["fit_photos"]) == {"bounded", "free"} and auto["chosen"] == "free"
    # measured: bounded 0.77, free 0.0007 (ΔE00 of the fit photo)
    assert auto["fit_photos"]["free"]["p"] < 0.5 * auto["fit_photos"]["bounded"]["p"]
    assert rep["extensions"]["depth_reach"] == "free" and "depth_tint.amount" not in res.params["food"]
    assert load_preset(out / "food.toml").values["depth_tint.amount"] == 1.0

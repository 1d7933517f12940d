"""More scatter lobes (issue #13, extension 1): ``[scatter2]`` / ``[scatter3]``.

Each extra lobe is the seed's uniform-tint scatter (course notes ch. 2 section 3) with its own
distance, pre/post tint and amount, blurred by the same IIR on the same grid and summed with
``[scatter]`` before the smooth max: a sum of Gaussians (d'Eon & Luebke 2007, "Advanced
Techniques for Realistic Real-Time Skin Rendering", GPU Gems 3 ch. 14). Presets without the
sections shade the one-lobe program unchanged.
"""
from __future__ import annotations

import dataclasses
import glob
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from jax.test_util import check_grads

from lookdev import shading
from lookdev.extras import synth
from lookdev.fitting.fitter import fit, make_unknowns, plan_fit
from lookdev.fitting.unknowns import DEFAULT_KEYS, DEPTH_KEYS, default_keys, select_params
from lookdev.io import preset as P
from lookdev.io.errors import LookdevError
from lookdev.io.packet import load_packet
from lookdev.shading import scatter
from lookdev.tools.rendering import RenderCache, render

ROOT = Path(__file__).resolve().parents[1]
TINY = shading.RenderSettings(ss=1, grid=20, surface_samples=1500, gummi_res=48, gummi_layers=4,
                              lights=shading.Quality.draft())
CAM = {"position": [0.0, 0.0, 60.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0}
KEY = [{"kind": "rect", "position": [30.0, 30.0, 40.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
        "size": [40.0, 40.0], "color": [1.0, 1.0, 1.0], "intensity": 2.0},
       {"kind": "dome", "color": [1.0, 1.0, 1.0], "intensity": 0.05}]
# from behind the ball toward the camera: what the camera sees is scatter (the backlit photo)
BACK = [{"kind": "distant", "direction": [-0.3, 0.2, 1.0], "color": [1.0, 1.0, 1.0], "intensity": 4.0},
        {"kind": "dome", "color": [1.0, 1.0, 1.0], "intensity": 0.05}]
MD = {"food": 14.0}   # one grid margin for every static below, so lobes blur on identical grids


def lobed(**sections) -> P.Preset:
    data = {"format": "lookdev-material/1", "name": "lobed", "units": "mm",
            "diffuse": {"color": [0.25, 0.2, 0.15]},
            "scatter": {"distance": 1.0, "pre_tint": [1.0, 0.8, 0.6], "post_tint": [1.0, 0.9, 0.8], "amount": 0.7,
                        "blend": 0.3}}
    data.update(sections)
    return P.preset_from_dict(data)


LOBE2 = {"distance": 6.0, "pre_tint": [1.0, 0.4, 0.2], "post_tint": [0.9, 0.7, 0.6], "amount": 0.5}


@pytest.fixture(scope="module")
def ball(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("lobes")
    pk = load_packet(synth.write_packet(tmp / "ball", "ball", [synth.SynthObject("ball", trimesh.creation.icosphere(3, radius=10.0), "food")],
                                        [synth.SynthPhoto("p", CAM, KEY, size=(24, 24))]))
    return pk, RenderCache().scene(pk)


def _static(ball, preset, lobes=None, settings=TINY):
    pk, sc = ball
    return shading.build_static(pk, sc, pk.photos[0], {"food": preset}, settings, max_distance=MD, lobes=lobes)


def _terms(ball, preset, st):
    return {k: np.asarray(v) for k, v in
            shading.shade_terms(shading.preset_params({"food": preset}, st, ball[0].units), st).items()}


def test_keys_loading_and_errors(tmp_path):
    p = lobed(scatter2=LOBE2)
    assert "scatter2" in p.sections and "scatter3" not in p.sections
    assert p.values["scatter2.distance"] == 6.0 and p.values["scatter3.amount"] == 0.0   # absent = off
    assert shading.used_lobes({"a": p}) == 2 and shading.used_lobes({"a": lobed()}) == 1
    assert shading.used_lobes({"a": lobed(scatter3={"amount": 0.2})}) == 3
    # a length converts on bind like scatter.distance
    cm = P.preset_from_dict({**P.to_dict(p), "units": "cm"})
    assert cm.converted("mm").values["scatter2.distance"] == pytest.approx(60.0)
    # round trip through the TOML writer
    P.save_preset(p, tmp_path / "p.toml")
    assert P.load_preset(tmp_path / "p.toml").values == p.values
    # bad input: one line naming the file and key
    f = tmp_path / "bad.toml"
    f.write_text(P.dumps(p).replace("distance = 6", "distance = -6"))
    with pytest.raises(LookdevError, match=r"bad\.toml: scatter2\.distance"):
        P.load_preset(f)
    f.write_text(P.dumps(p).replace("[scatter2]", "[scatter2]\nblend = 0.2"))
    with pytest.raises(LookdevError, match=r"bad\.toml: scatter2\.blend: unknown key"):
        P.load_preset(f)


def test_two_lobes_are_the_sum_of_their_one_lobe_renders(ball):
    """Linearity: the 2-lobe scatter term = lobe 1 alone (one-lobe preset) + lobe 2 alone (its
    values as the one lobe of a one-lobe preset), each on the same grid."""
    two = lobed(scatter2=LOBE2)
    st2 = _static(ball, two)
    assert st2.lobes == 2
    first = lobed()
    second = lobed(scatter={**LOBE2, "blend": 0.3})
    st1 = _static(ball, first)
    assert st1.lobes == 1
    t2, a, b = _terms(ball, two, st2), _terms(ball, first, st1), _terms(ball, second, st1)
    assert a["scatter"].max() > 0.01 and b["scatter"].max() > 0.01
    np.testing.assert_allclose(t2["scatter"], a["scatter"] + b["scatter"], rtol=2e-5, atol=1e-7)
    # summed before the one smooth max (scatter.blend), not blended lobe by lobe
    from lookdev.shading import blend
    np.testing.assert_allclose(t2["base"], np.asarray(blend.smooth_max(t2["diffuse"], t2["scatter"], 0.3)),
                               rtol=2e-5, atol=1e-7)


def test_drift_each_lobe_is_a_direct_scatter_call(ball):
    """The lobe sum in shade is scatter_radiance(amount_k, scatter.scatter(geom, E pre_k, d_k / voxel,
    1, post_k)) summed over k: the functions that own the term, no inlined copy."""
    three = lobed(scatter2=LOBE2, scatter3={"distance": 3.0, "pre_tint": [0.2, 0.5, 1.0], "amount": 0.3})
    st = _static(ball, three)
    assert st.lobes == 3
    v = three.converted(ball[0].units).values
    t = _terms(ball, three, st)
    (grp,) = st.groups
    P_ = st.pos.shape[0]
    want = np.zeros((P_, 3), np.float32)
    for sec in P.LOBE_SECTIONS:
        blurred = np.zeros((P_, 3), np.float32)
        e = grp.e_scatter * (np.asarray(v[f"{sec}.pre_tint"]) * np.asarray(grp.sample_amount)[:, None])
        blurred[np.asarray(grp.pix)] = scatter.scatter(grp.geom, e, v[f"{sec}.distance"] / grp.voxel, np.ones(3),
                                                       v[f"{sec}.post_tint"])
        want += np.asarray(scatter.scatter_radiance(np.full(P_, v[f"{sec}.amount"], np.float32) * st.pv_scatter, blurred))
    np.testing.assert_allclose(t["scatter"], want, rtol=2e-5, atol=1e-7)


def test_three_rgb_lobes_are_the_incredibles_per_channel_model(ball):
    """Pure R, G, B pre tints with distances d_R, d_G, d_B: channel c of the image is channel c
    of a one-lobe render with distance d_c (the per-channel predecessor the seed describes)."""
    d = (8.0, 3.0, 1.0)
    rgb = P.preset_from_dict({
        "format": "lookdev-material/1", "name": "rgb", "units": "mm", "diffuse": {"color": [0.1, 0.1, 0.1]},
        "scatter": {"distance": d[0], "pre_tint": [1, 0, 0], "amount": 1.0, "blend": 0.2},
        "scatter2": {"distance": d[1], "pre_tint": [0, 1, 0], "amount": 1.0},
        "scatter3": {"distance": d[2], "pre_tint": [0, 0, 1], "amount": 1.0}})
    st3 = _static(ball, rgb)
    assert st3.lobes == 3
    img = np.asarray(shading.shade(shading.preset_params({"food": rgb}, st3, ball[0].units), st3))
    st1 = _static(ball, lobed())
    for c in range(3):
        one = P.preset_from_dict({"format": "lookdev-material/1", "name": "one", "units": "mm",
                                  "diffuse": {"color": [0.1, 0.1, 0.1]},
                                  "scatter": {"distance": d[c], "amount": 1.0, "blend": 0.2}})
        ref = np.asarray(shading.shade(shading.preset_params({"food": one}, st1, ball[0].units), st1))
        assert ref[..., c].max() > 0.01
        np.testing.assert_allclose(img[..., c], ref[..., c], rtol=2e-5, atol=1e-7, err_msg=f"channel {c}")
    # and the channels really differ in distance (else the test would not tell lobes apart)
    assert not np.allclose(img[..., 0] / img[..., 0].max(), img[..., 2] / img[..., 2].max(), atol=1e-2)


def test_gradients_of_lobe_two(ball):
    """jax.test_util.check_grads (order 1, fwd and rev) of shade in scatter2's distance, tints and amount."""
    small = dataclasses.replace(TINY, grid=12, surface_samples=400)
    two = lobed(scatter2=LOBE2)
    st = _static(ball, two, settings=small)
    base = shading.preset_params({"food": two}, st, ball[0].units)

    def img(x):
        p = dict(base)
        p["scatter2.distance"] = x[0:1]
        p["scatter2.pre_tint"] = x[1:4][None]
        p["scatter2.post_tint"] = x[4:7][None]
        p["scatter2.amount"] = x[7:8]
        return shading.shade(p, st)

    x0 = jnp.asarray([6.0, 1.0, 0.4, 0.2, 0.9, 0.7, 0.6, 0.5], jnp.float32)
    g = jax.jacfwd(jax.jit(img))(x0)
    assert np.all(np.isfinite(np.asarray(g))) and float(jnp.abs(g[..., 0]).max()) > 0   # distance moves pixels
    check_grads(jax.jit(img), (x0,), order=1, modes=("fwd", "rev"), eps=1e-2, atol=2e-2, rtol=2e-2)


def test_library_presets_render_with_the_one_lobe_program(ball):
    """Every materials/*.toml: one lobe is built, the extra lobes' keys are never read (wild
    values change no bit), and forcing the lobe code on with its lobes off adds exactly 0."""
    files = [f for f in sorted(glob.glob(str(ROOT / "materials" / "*.toml")))
             if not {"scatter2", "scatter3"} & P.load_preset(f).sections]
    assert len(files) >= 16   # the sixteen one-lobe library presets (a later lobed one is skipped here)
    pk, sc = ball
    for f in files:
        p = P.load_preset(f)
        st = shading.build_static(pk, sc, pk.photos[0], {"food": p}, TINY)
        assert st.lobes == 1, f
        prm = shading.preset_params({"food": p}, st, pk.units)
        img = np.asarray(shading.shade_jit(prm, st))
        wild = dict(prm, **{k: prm[k] * 0 + 3.0 for k in prm if k.startswith(("scatter2.", "scatter3."))})
        np.testing.assert_array_equal(np.asarray(shading.shade_jit(wild, st)), img, err_msg=f)
        if "scatter" in st.terms:
            on = dataclasses.replace(st, lobes=3)
            np.testing.assert_allclose(np.asarray(shading.shade_jit(prm, on)), img, rtol=1e-6, atol=1e-9, err_msg=f)


def test_default_fit_adds_lobe_two_by_its_start_rule(tmp_path):
    """The rule (issue #13): a default fit has two scatter lobes. A start preset without
    [scatter2] gets one by unknowns.lobe_start (1.5 x scatter.distance, warm pre tint, amount 0.5);
    a start with [scatter2] keeps its values; --lobes 1 is the one-lobe fit (DEFAULT_KEYS);
    --params alone fits only what it names."""
    assert select_params(None) == DEFAULT_KEYS
    assert not [k for k in DEFAULT_KEYS if k.startswith(("scatter2", "scatter3"))]
    assert default_keys(2) == DEFAULT_KEYS + ("scatter2.distance", "scatter2.pre_tint", "scatter2.post_tint",
                                              "scatter2.amount")
    assert select_params("scatter2") == ("scatter2.distance", "scatter2.pre_tint", "scatter2.post_tint",
                                         "scatter2.amount")
    pk = synth.write_packet(tmp_path / "pk", "pk", [synth.SynthObject("ball", trimesh.creation.icosphere(2, radius=10.0), "food")],
                            [synth.SynthPhoto("p", CAM, BACK, size=(16, 16))])
    plan = plan_fit(pk, lobed(scatter2=LOBE2))
    assert plan.keys == default_keys(2) + DEPTH_KEYS and plan.work["food"].values["scatter2.distance"] == 6.0
    assert plan.extensions["lobes"] == 2 and plan.extensions["lobe_start"]["food"]["scatter2"] == "start preset"
    plan = plan_fit(pk, lobed())
    w = plan.work["food"].values
    assert "scatter2" in plan.work["food"].sections and "scatter2" not in plan.starts["food"].sections
    assert w["scatter2.distance"] == pytest.approx(1.5 * w["scatter.distance"])
    assert w["scatter2.amount"] == 0.5 and tuple(w["scatter2.pre_tint"]) == pytest.approx((1.0, 0.45, 0.2))
    assert plan.extensions["lobe_start"]["food"]["scatter2"] == "unknowns.lobe_start"
    assert plan_fit(pk, lobed(), lobes=1).keys == DEFAULT_KEYS + DEPTH_KEYS   # the default depth tint (ext. 2)
    assert "scatter2" not in plan_fit(pk, lobed(), lobes=1).work["food"].sections
    # lobe 2 is fitted as its own product scatter2.color (the same split_product rule as scatter.color)
    unk = make_unknowns(plan, {"food"})
    assert [v.comp for v in unk.vars if v.key == "scatter2.color"] == [0, 1, 2]
    assert not any(v.key in ("scatter2.amount", "scatter2.pre_tint", "scatter2.post_tint") for v in unk.vars)
    back = unk.params_at(unk.z0, 1)
    np.testing.assert_allclose(back["scatter2.pre_tint"][0], (1.0, 0.45, 0.2), rtol=1e-5)
    np.testing.assert_allclose(back["scatter2.post_tint"][0], 1.0, rtol=1e-5)
    # naming scatter2 switches it on from its documented defaults when the start lacks it
    plan = plan_fit(pk, lobed(), params="scatter.distance,scatter2.distance")
    assert "scatter2" in plan.work["food"].sections and plan.work["food"].values["scatter2.amount"] == 1.0
    assert shading.lobes_of_keys(plan.keys) == 2
    with pytest.raises(LookdevError, match="--lobes"):
        plan_fit(pk, lobed(), lobes=4)


def truth2() -> P.Preset:
    return P.preset_from_dict({
        "format": "lookdev-material/1", "name": "truth2", "units": "mm",
        "diffuse": {"color": [0.15, 0.12, 0.1]},
        "scatter": {"distance": 1.0, "pre_tint": [1.0, 0.9, 0.8], "amount": 0.8, "blend": 0.2},
        "scatter2": {"distance": 6.0, "pre_tint": [1.0, 0.5, 0.3], "amount": 0.6}})


def test_two_lobe_recovery_and_fit_json(tmp_path):
    """A packet rendered with a known 2-lobe preset (1 mm and 6 mm): fitting both distances and
    lobe 2's amount from a perturbed start recovers the distances within 5 %, with standard
    errors in fit.json."""
    folder = tmp_path / "pk"
    obj = [synth.SynthObject("ball", trimesh.creation.icosphere(3, radius=10.0), "food")]
    photos = [synth.SynthPhoto("key", CAM, KEY, size=(40, 40)), synth.SynthPhoto("back", CAM, BACK, size=(40, 40))]
    synth.write_packet(folder, "two-lobes", obj, photos)
    for ph in photos:
        ph.image = render(folder, ph.name, {"food": truth2()}, quality="draft").image
    synth.write_packet(folder, "two-lobes", obj, photos)
    start = P.with_values(truth2(), {"scatter.distance": 1.4, "scatter2.distance": 4.5, "scatter2.amount": 0.4})
    keys = "scatter.distance,scatter2.distance,scatter2.amount"
    res = fit(folder, start, params=keys, max_steps=30, out=tmp_path / "out", quality="draft", progress=False,
              residual_ss=None)   # the truth's own sampling (draft's 2x2): a perfect fit exists
    got = res.params["food"]
    assert got["scatter.distance"] == pytest.approx(1.0, rel=0.05), got
    assert got["scatter2.distance"] == pytest.approx(6.0, rel=0.05), got
    doc = json.loads((tmp_path / "out" / "fit.json").read_text())
    se = doc["slots"]["food"]["stderr"]
    assert set(se) == set(keys.split(","))
    assert 0 < se["scatter.distance"] < 0.5 and 0 < se["scatter2.distance"] < 2.0, se
    assert P.load_preset(tmp_path / "out" / "food.toml").values["scatter2.distance"] == pytest.approx(got["scatter2.distance"], rel=1e-5)
    for p in doc["photos"]:
        assert p["delta_e2000_mean_after"] < p["delta_e2000_mean_before"]


def test_variants_cook_and_rot_every_lobe():
    """raw -> cooked / fresh -> rotten apply [scatter]'s rules to [scatter2] too (a lobe left raw
    would glow through the cooked food)."""
    from lookdev.tools.variants import make_variant

    p = lobed(scatter2=LOBE2)
    rot = make_variant(p, "rotten", 1.0)
    for sec in ("scatter", "scatter2"):
        assert rot.values[f"{sec}.amount"] < p.values[f"{sec}.amount"], sec
        assert rot.values[f"{sec}.distance"] != p.values[f"{sec}.distance"], sec
    cooked = make_variant(p, "cooked", 1.0)
    assert cooked.values["scatter2.pre_tint"] != p.values["scatter2.pre_tint"]
    assert "scatter3" not in cooked.sections and "scatter3" not in rot.sections

"""Drift guard: every term ``shade`` assembles is the one function that owns it.

The model once had a second, inlined copy of several terms (Gummi thickness, attenuation, the
coat, the hue jitter) that the renderer ran while the tests tested the other. Here a scene
that switches every term on is shaded through ``shading.shade_terms`` / ``shade`` and each
term is compared with a direct call of its module's function on the same static data.
"""
import numpy as np
import pytest
import trimesh

from lookdev.shading import blend
from lookdev.shading import cards
from lookdev.shading import gummi
from lookdev.shading import scatter
from lookdev import shading
from lookdev.shading import textures
from lookdev.io.packet import load_packet
from lookdev.io.preset import LOBE_SECTIONS, default_preset, with_values
from lookdev.tools.rendering import RenderCache
from lookdev.extras.synth import SynthObject, SynthPhoto, write_packet

TINY = shading.RenderSettings(ss=1, grid=20, surface_samples=1500, gummi_res=64, gummi_layers=4,
                              lights=shading.Quality.draft())
CAM = {"position": [0.0, 0.0, 60.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0}
LIGHTS = [{"kind": "rect", "position": [30.0, 30.0, 40.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
           "size": [40.0, 40.0], "color": [1.0, 1.0, 1.0], "intensity": 2.0, "gummi": 0.7},
          {"kind": "distant", "direction": [0.2, 0.0, 1.0], "color": [1.0, 0.9, 0.8], "intensity": 3.0},
          {"kind": "dome", "color": [1.0, 1.0, 1.0], "intensity": 0.05}]
# every term on; a coat stronger than 1 pins which clip the coat uses; a second scatter lobe
VALUES = {"scatter2.distance": 5.0, "scatter2.pre_tint": [1.0, 0.5, 0.3], "scatter2.post_tint": [0.9, 0.8, 0.7],
          "scatter2.amount": 0.4,
          "coat.strength": 1.6, "coat.softness": 0.3, "coat.ior": 1.47, "jitter.hue": 0.2, "jitter.value": 0.3,
          "texture.cellular_color": 0.4, "texture.cellular_scale": 4.0, "texture.noise_color": 0.3,
          "texture.noise_scale": 3.0, "browning.amount": 0.6, "browning.color": [0.4, 0.2, 0.05], "browning.scale": 5.0}


@pytest.fixture(scope="module")
def scene(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("terms")
    pk = load_packet(write_packet(tmp / "ball", "ball", [SynthObject("ball", trimesh.creation.icosphere(3, radius=10.0), "food")],
                                  [SynthPhoto("p", CAM, LIGHTS, size=(32, 32))]))
    preset = with_values(default_preset("ball"), VALUES)
    cache = RenderCache()
    sc = cache.scene(pk)
    st = shading.build_static(pk, sc, pk.photos[0], {"food": preset}, TINY)
    params = shading.preset_params({"food": preset}, st, pk.units)
    return pk, sc, preset.converted(pk.units).values, st, params


def _per_point(v, st):
    a = np.asarray(v, np.float32)
    return np.broadcast_to(a, (st.pos.shape[0],) + a.shape).copy()


def test_each_term_of_shade_is_a_direct_call_of_its_function(scene):
    pk, sc, v, st, params = scene
    t = {k: np.asarray(x) for k, x in shading.shade_terms(params, st).items()}
    assert set(t) == set(shading.TERMS)
    P = st.pos.shape[0]
    assert P > 100 and all(x.shape == (P, 3) and np.all(np.isfinite(x)) for x in t.values())
    pp = lambda k: _per_point(v[k], st)  # noqa: E731
    close = lambda a, b: np.testing.assert_allclose(a, np.asarray(b), rtol=2e-5, atol=1e-6)  # noqa: E731

    albedo = textures.albedo(pp("diffuse.color"), st.tex_cell, pp("texture.cellular_color"), st.tex_noise,
                             pp("texture.noise_color"), st.tex_brown, pp("browning.amount"), pp("browning.color"),
                             st.jitter, pp("jitter.hue"), pp("jitter.value"))
    close(t["albedo"], albedo)
    # the jitter is textures' Oklab rotation of the object's own numbers
    raw = textures.albedo(pp("diffuse.color"), st.tex_cell, pp("texture.cellular_color"), st.tex_noise,
                          pp("texture.noise_color"), st.tex_brown, pp("browning.amount"), pp("browning.color"),
                          np.zeros((P, 2), np.float32), pp("jitter.hue"), pp("jitter.value"))
    close(t["albedo"][:1], textures.jitter("ball", v["jitter.hue"], v["jitter.value"], np.asarray(raw)[:1]))

    (grp,) = st.groups
    # the scatter term: one lobe per [scatter], [scatter2] (each scatter.scatter on the same grid),
    # summed before the smooth max
    assert st.lobes == 2
    scat = np.zeros((P, 3), np.float32)
    for sec in LOBE_SECTIONS[:st.lobes]:
        pre = np.asarray(v[f"{sec}.pre_tint"]) * np.asarray(grp.sample_amount)[:, None]
        blurred = np.zeros((P, 3), np.float32)
        blurred[np.asarray(grp.pix)] = scatter.scatter(grp.geom, grp.e_scatter * pre, v[f"{sec}.distance"] / grp.voxel,
                                                       np.ones(3), v[f"{sec}.post_tint"])
        scat += np.asarray(scatter.scatter_radiance(pp(f"{sec}.amount") * st.pv_scatter, blurred))
    soft = np.asarray(st.e_diffuse).copy()
    soft[np.asarray(grp.pix)] = scatter.scatter(grp.geom, grp.e_soft, v["diffuse.softening_distance"] / grp.voxel,
                                                np.ones(3), np.ones(3))
    close(t["diffuse"], scatter.softened_diffuse(albedo, st.e_diffuse, soft, pp("diffuse.softening"), st.fleck))
    close(t["scatter"], scat)
    close(t["base"], blend.smooth_max(t["diffuse"], t["scatter"], v["scatter.blend"]))
    # no [crumb] here: the crumb term is the base itself (tests/test_crumb.py checks it with a crumb)
    assert st.crumb is None
    np.testing.assert_array_equal(t["crumb"], t["base"])

    close(t["gummi"], gummi.gummi_radiance(albedo, pp("gummi.amount"), st.gummi_e, pp("gummi.falloff"), st.gummi_t))
    assert t["gummi"].max() > 0
    close(t["coated"], cards.coat(st.cards, st.pos, st.nrm, st.view, t["base"] + t["gummi"], pp("coat.strength"),
                                  pp("coat.softness"), pp("coat.ior")))
    close(t["cards"], cards.card_reflection(st.cards, st.pos, st.nrm, st.view, pp("reflection.strength"),
                                            pp("reflection.softness"), pp("reflection.ior")))
    close(t["specular"], cards.specular(st.nrm, st.view, st.spec_l, st.spec_e, pp("specular.strength"),
                                        pp("specular.roughness"), pp("reflection.ior")))
    assert t["cards"].max() > 0 and t["specular"].max() > 0

    img = np.asarray(shading.shade(params, st))
    close(img, shading.resolve(t["coated"] + t["cards"] + t["specular"], st))


def test_static_gummi_data_is_gummi_modules_own(scene):
    """The per-light thickness and unabsorbed light in the static data are gummi.py's functions."""
    pk, sc, v, st, params = scene
    gl = [L for L in pk.photos[0].lights if L.kind != "dome" and L.gummi > 0]
    assert st.gummi_t.shape[1] == len(gl) == 2
    pos, nrm = np.asarray(st.pos), np.asarray(st.nrm)
    for i, L in enumerate(gl):
        tmap = gummi.thickness_map_for_light(L, sc, res=TINY.gummi_res, layers=TINY.gummi_layers)
        np.testing.assert_allclose(st.gummi_t[:, i], gummi.thickness_at(tmap, pos, blur=TINY.gummi_blur, normals=nrm),
                                   rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(st.gummi_e[:, i], gummi.gummi_light(L, pos, nrm) * L.gummi, rtol=1e-6, atol=1e-7)
    assert float(np.max(st.gummi_t)) > 1.0   # the far side is reached through the ball


def test_a_coat_stronger_than_one_keeps_the_base_it_transmits(scene):
    """cards.coat's documented clip: the base loses at most F_coat, never all of itself."""
    pk, sc, v, st, params = scene
    t = shading.shade_terms(params, st)
    base = np.asarray(t["base"] + t["gummi"])
    refl = np.asarray(cards.card_reflection(st.cards, st.pos, st.nrm, st.view, v["coat.strength"], v["coat.softness"],
                                            v["coat.ior"]))
    F = np.asarray(cards.fresnel(np.sum(np.asarray(st.nrm) * np.asarray(st.view), -1), v["coat.ior"]))
    np.testing.assert_allclose(np.asarray(t["coated"]) - refl, base * (1.0 - F)[:, None], rtol=1e-4, atol=1e-6)

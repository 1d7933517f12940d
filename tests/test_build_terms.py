"""Static data is built only for the terms the presets use, and leaving a term out changes no pixel."""
import numpy as np
import pytest

from lookdev import shading
from lookdev.extras.synth import sphere_packet
from lookdev.geometry.scene import build_scene
from lookdev.io.packet import load_packet
from lookdev.io.preset import default_preset, preset_from_dict, with_values

LIGHTS = [{"kind": "rect", "position": [30.0, 40.0, 40.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
           "size": [20.0, 20.0], "color": [1.0, 1.0, 1.0], "intensity": 4.0},
          {"kind": "distant", "direction": [0.3, -0.2, 1.0], "color": [1.0, 0.9, 0.8], "intensity": 2.0}]


@pytest.fixture(scope="module")
def packet(tmp_path_factory):
    pk = load_packet(sphere_packet(tmp_path_factory.mktemp("terms"), size=(40, 40), lights=LIGHTS))
    return pk, build_scene(pk)


def _render(pk, scene, preset, terms=None):
    pr = {"food": preset.converted(pk.units)}
    st = shading.build_static(pk, scene, pk.photos[0], pr, "draft", terms=terms)
    return st, np.asarray(shading.shade_jit(shading.preset_params(pr, st, pk.units), st))


def test_lambertian_preset_builds_no_optional_term_and_renders_the_same(packet):
    pk, scene = packet
    lambert = preset_from_dict({"format": "lookdev-material/1", "name": "food", "diffuse": {"color": [0.6, 0.4, 0.2]}})
    assert shading.used_terms({"food": lambert}) == frozenset()
    lean, img = _render(pk, scene, lambert)
    full, img_all = _render(pk, scene, lambert, terms=shading.OPTIONAL_TERMS)
    assert lean.terms == () and full.terms == shading.OPTIONAL_TERMS
    assert lean.groups == () and lean.cards == [] and lean.gummi_t.shape[1] == 0 and lean.spec_l.shape[1] == 0
    assert full.groups and full.cards and full.gummi_t.shape[1] == 2 and full.spec_l.shape[1] == 2
    assert img.max() > 0.05
    np.testing.assert_array_equal(img, img_all)   # bit-identical: a term at strength 0 adds exactly 0


@pytest.mark.parametrize("key,term", [("scatter.amount", "scatter"), ("diffuse.softening", "scatter"),
                                      ("gummi.amount", "gummi"), ("reflection.strength", "cards"),
                                      ("specular.strength", "specular"), ("bounce.amount", "bounce")])
def test_each_strength_switches_its_term_on(key, term):
    off = {k: 0.0 for k in ("scatter.amount", "diffuse.softening", "gummi.amount", "reflection.strength",
                            "specular.strength")}
    p = with_values(default_preset("food"), {**off, key: 0.5})
    assert shading.used_terms({"food": p}) == {term}
    assert term in shading.terms_of_keys([key])


def test_the_full_preset_builds_everything_and_each_term_shows(packet):
    pk, scene = packet
    gen = default_preset("food")
    st, img = _render(pk, scene, gen)
    # every term but bounce ([bounce] is not in the default preset; tests/test_bounce.py has it)
    assert st.terms == tuple(t for t in shading.OPTIONAL_TERMS if t != "bounce")
    for key in ("scatter.amount", "gummi.amount", "reflection.strength", "specular.strength"):
        _, without = _render(pk, scene, with_values(gen, {key: 0.0}), terms=shading.OPTIONAL_TERMS)
        assert np.abs(img - without).max() > 1e-3, key   # the term is really in the picture

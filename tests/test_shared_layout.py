"""A packet's photos laid out alike (shading.build_static ``shared_layout``): every photo gets the
packet's card slots (cards.card_layout / laid_out, dark cards where it has fewer) and its
specular and Gummi light arrays padded to the packet's most (static.light_layout, unlit lights),
so photos lit differently run one shade program, and the pictures do not change.

Why it matters (issue #14): potato-sphere's rim-left holdout (a sphere light) compiled a second
image program beside its rect-lit photos, ~2 CPU s with an empty compile cache; each of the
nine reference packets had two to four image programs.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh

from lookdev import shading
from lookdev.extras import synth
from lookdev.geometry.scene import build_scene
from lookdev.io import preset as P
from lookdev.io.packet import load_packet
from lookdev.shading import cards as C
from lookdev.shading.static import light_layout

RECT = {"kind": "rect", "position": [-40.0, 40.0, 50.0], "look_at": [0.0, 0.0, 0.0], "size": [30.0, 30.0],
        "color": [1.0, 1.0, 1.0], "intensity": 4.0}
SPHERE = {"kind": "sphere", "position": [45.0, 20.0, 40.0], "size": [6.0], "color": [1.0, 0.9, 0.8], "intensity": 30.0}
SUN = {"kind": "distant", "direction": [0.3, -0.2, -1.0], "color": [1.0, 1.0, 1.0], "intensity": 1.5}
DOME = {"kind": "dome", "color": [0.8, 0.9, 1.0], "intensity": 0.1}
CAM = {"position": [0.0, 0.0, 60.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0}

# a library preset with every core term (scatter, Gummi, cards, specular); the rough variant
# takes the GGX card path (rough_card_reflection), where a rect card is an area integral
POTATO = P.load_preset(Path(__file__).resolve().parent.parent / "materials" / "potato-raw.toml")
ROUGH = dataclasses.replace(POTATO, values={**POTATO.values, "reflection.roughness": 0.2})


@pytest.fixture(scope="module")
def packet(tmp_path_factory):
    """One ball from one camera under four lightings: rect key + dome (cards rect, dome; one
    specular and one Gummi light), sphere key + dome (sphere, dome), rect + sun + dome (two
    specular and two Gummi lights), and the rect key alone (no card but the rect's, no sky behind)."""
    folder = tmp_path_factory.mktemp("layout")
    ball = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    photos = [synth.SynthPhoto("rect", CAM, [RECT, DOME], size=(40, 40)),
              synth.SynthPhoto("sphere", CAM, [SPHERE, DOME], size=(40, 40)),
              synth.SynthPhoto("two", CAM, [RECT, SUN, DOME], size=(40, 40)),
              synth.SynthPhoto("no-dome", CAM, [RECT], size=(40, 40))]
    synth.write_packet(folder, "layout", [synth.SynthObject("ball", ball, "food")], photos)
    pk = load_packet(folder)
    return pk, build_scene(pk)


@pytest.fixture(scope="module")
def statics(packet):
    """statics(preset, shared) -> {photo: StaticPhoto}, each built once per module."""
    pk, scene = packet
    made = {}

    def get(preset, shared):
        key = (preset.values.get("reflection.roughness", 0.0), shared)
        if key not in made:
            made[key] = {ph.name: shading.build_static(pk, scene, ph, {"food": preset}, "draft", shared_layout=shared)
                         for ph in pk.photos}
        return made[key]
    return get


def test_the_layout_is_every_photos_cards_in_the_order_they_first_appear(packet):
    pk, _ = packet
    assert C.card_layout(pk.photos) == (("rect", None), ("dome", None), ("sphere", None))
    assert [c.shape for c in C.laid_out(C.cards_for_photo(pk.photo("no-dome")), C.card_layout(pk.photos))] == \
        ["rect", "dome", "sphere"]
    own = C.cards_for_photo(pk.photo("sphere"))
    out = C.laid_out(own, C.card_layout(pk.photos))
    assert [c.shape for c in out] == ["rect", "dome", "sphere"]
    assert np.all(np.asarray(out[0].radiance) == 0)            # the dark placeholder
    assert out[1] is own[1] and out[2] is own[0]                # the photo's own cards, untouched
    assert light_layout(pk.photos) == (2, 2)             # "two": rect + sun


@pytest.mark.parametrize("shape", C.SHAPES)
@pytest.mark.parametrize("pattern", [None, (4.0, 0.5, 11)])
def test_a_dark_card_adds_exactly_zero_and_a_zero_gradient(shape, pattern):
    rng = np.random.default_rng(3)
    p = jnp.asarray(rng.normal(size=(64, 3)) * 5.0, jnp.float32)
    r = rng.normal(size=(64, 3))
    r = jnp.asarray(r / np.linalg.norm(r, axis=1, keepdims=True), jnp.float32)
    card = C.dark_card(shape, pattern)
    assert np.all(np.asarray(C.card_radiance(card, p, r, 0.3)) == 0.0)
    g = jax.grad(lambda s: jnp.sum(C.card_radiance(card, p, r, s)))(0.3)
    assert float(g) == 0.0
    n = r   # any unit normals; view = the reflected direction's mirror
    rough = C.rough_card_reflection((card,), p, n, r, jnp.ones(64), jnp.full(64, 0.2), jnp.full(64, 1.4),
                                    jnp.full(64, 0.2))
    assert np.all(np.asarray(rough) == 0.0)


def test_lights_are_padded_with_unlit_lights(statics):
    sts, own = statics(POTATO, True), statics(POTATO, False)
    for name in ("rect", "sphere"):
        st, o = sts[name], own[name]
        assert o.spec_e.shape[1] == o.gummi_e.shape[1] == 1
        assert st.spec_e.shape[1] == st.gummi_e.shape[1] == st.spec_l.shape[1] == st.gummi_t.shape[1] == 2
        np.testing.assert_array_equal(np.asarray(st.spec_e[:, :1]), np.asarray(o.spec_e))
        assert np.all(np.asarray(st.spec_e[:, 1:]) == 0) and np.all(np.asarray(st.gummi_e[:, 1:]) == 0)


@pytest.mark.parametrize("preset", [POTATO, ROUGH], ids=["mirror-cards", "rough-cards"])
def test_the_packets_photos_share_one_shade_program_and_the_same_pictures(packet, statics, preset):
    """Through ``shading.shade_jit``, what render, report and the fit's images call: it also leaves
    the photo's ``behind`` out of its arguments (``shade`` never reads it; "no-dome" has none)."""
    from lookdev.shading import model

    pk, _ = packet
    shared, own = statics(preset, True), statics(preset, False)
    assert shared["no-dome"].behind is None and shared["rect"].behind is not None
    jax.clear_caches()   # a count of this test's programs only
    for name, st in shared.items():
        params = shading.preset_params({"food": preset}, st, pk.units)
        img = np.asarray(shading.shade_jit(params, st))
        ref = np.asarray(shading.shade(params, own[name]))
        assert np.all(np.isfinite(img)) and img.max() > 0.05
        # the same picture: the extra slots add exactly 0; what differs is XLA's rounding (jit
        # against op by op, and where the array shapes change: highlights, where GGX's peak amplifies it)
        np.testing.assert_allclose(img, ref, rtol=1e-4, atol=1e-6)
    assert model._shade_jit._cached._cache_size() == 1
    # each photo's own cards and lights: one program each (what the layout saves)
    for name, st in own.items():
        jax.block_until_ready(shading.shade_jit(shading.preset_params({"food": preset}, st, pk.units), st))
    assert model._shade_jit._cached._cache_size() == 1 + len(own)

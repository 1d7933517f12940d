"""Gallery rig, shapes, the canonical-size scaling, contact sheets and turntable strips (tiny renders)."""
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from lookdev.io.errors import LookdevError
from lookdev.tools.gallery import (CANON_MM, SHAPES, Rig, contact_sheet, gallery, gallery_hints, rig_packet, scaled_preset,
                             quality_settings, shape_mesh, turntable_strip)
from lookdev.io.images import read_image
from lookdev.io.packet import load_packet
from lookdev.io.preset import load_preset, preset_from_dict
from lookdev.tools.rendering import RenderCache, render

FAST = quality_settings("preview")  # small shadow maps, few dome directions, 2x2 supersampling


def _preset(**prov):
    return preset_from_dict({
        "format": "lookdev-material/1", "name": "probe", "units": "mm",
        "diffuse": {"color": [0.6, 0.3, 0.1], "softening": 0.4, "softening_distance": 1.0},
        "scatter": {"distance": 4.0, "pre_tint": [1.0, 0.8, 0.5], "post_tint": [1.0, 0.8, 0.6], "amount": 1.0, "blend": 0.3},
        "gummi": {"falloff": [0.1, 0.3, 0.6], "amount": 0.8},
        "reflection": {"strength": 1.5, "softness": 0.2, "ior": 1.34},
        "provenance": prov})


@pytest.mark.parametrize("kind", SHAPES)
def test_shapes_are_closed_and_sized(kind):
    m = shape_mesh(kind, 37.0, subdivisions=3)
    assert m.is_watertight and m.is_winding_consistent and m.volume > 0
    assert np.ptp(m.vertices, axis=0).max() == pytest.approx(37.0, rel=1e-6)
    assert np.allclose(0.5 * (m.vertices.min(0) + m.vertices.max(0)), 0.0, atol=1e-6)


def test_rig_packet_orbit_and_cards(tmp_path):
    pk = load_packet(rig_packet(tmp_path / "p", "sphere", 30.0, px=16, frames=4))
    assert [p.name for p in pk.photos] == ["f00", "f01", "f02", "f03"]
    pos = np.array([p.camera.position for p in pk.photos])
    assert np.allclose(np.linalg.norm(pos, axis=1), np.linalg.norm(pos[0]))   # an orbit around the food
    assert np.allclose(pos[:, 1], pos[0, 1]) and len({tuple(np.round(p, 3)) for p in pos}) == 4
    ph = pk.photos[0]
    assert len(ph.cards) == 1 and [L.kind for L in ph.lights] == ["rect", "rect", "rect", "dome"]
    assert ph.lights[1].scatter < 1.0  # fill light's scatter turned down (lighting chapter §3.1)
    bl = load_packet(rig_packet(tmp_path / "b", "sphere", 30.0, px=16, rig="backlit")).photos[0]
    lit = [L for L in bl.lights if L.intensity > 0]
    assert len(lit) == 1 and lit[0].position[0] == lit[0].position[1] == 0 and lit[0].position[2] < 0
    assert all(c.intensity == 0 for c in bl.cards) and bl.camera.position[2] > 0


def test_hints_and_errors():
    assert gallery_hints(_preset()) == ("sphere", 50.0)
    assert gallery_hints(_preset(gallery_shape="wedge", gallery_size=80.0)) == ("wedge", 80.0)
    with pytest.raises(LookdevError, match="gallery_shape"):
        gallery_hints(_preset(gallery_shape="teapot"))
    with pytest.raises(LookdevError, match="gallery_size"):
        gallery_hints(_preset(gallery_size=-3.0))


def test_canonical_scaling_matches_real_size(tmp_path):
    """Rendering at the canonical size with scaled lengths == rendering the food at its real size."""
    p = _preset(gallery_size=20.0)
    cache = RenderCache()
    real = load_packet(rig_packet(tmp_path / "real", "sphere", 20.0, px=24))  # the food at its real size
    a = render(real, "f00", {"food": p}, quality=FAST, cache=cache).image
    with Rig(FAST) as rig:
        b = rig.results(p, 24)[0].image
    # same rig in units of the radius, same preset in units of the radius: equal up to sampling noise
    assert np.abs(a - b).mean() < 0.02 * a.mean()
    s = scaled_preset(p, CANON_MM / 20.0)
    assert s.values["scatter.distance"] == pytest.approx(4.0 * 2.5)
    assert s.values["gummi.falloff"][1] == pytest.approx(0.3 / 2.5)
    assert s.values["diffuse.color"] == p.values["diffuse.color"]


def test_gallery_sheet_and_turntable(tmp_path):
    lemon = load_preset(Path(__file__).parent.parent / "materials" / "lemon.toml")
    ps = [_preset(), dataclasses.replace(lemon, provenance={})]  # both on the default sphere: one compile
    out = gallery(ps, tmp_path / "sheet.png", size=24, quality=FAST)
    img = read_image(out)
    assert img.shape[0] >= 24 and img.shape[1] >= 48 and out.exists()
    assert not list(tmp_path.glob(".*tmp*"))  # atomic write left nothing behind
    with Rig(FAST) as rig:
        strip = turntable_strip(ps[0], frames=2, size=24, rig=rig)
    assert strip.shape == (24, 48, 3) and strip.dtype == np.float32 and np.all(np.isfinite(strip))
    # the camera moves (lights stay): frames differ
    assert np.abs(strip[:, :24] - strip[:, 24:]).mean() > 1e-4


def test_contact_sheet_labels(tmp_path):
    tile = np.full((20, 20, 3), 0.2, np.float32)
    out = contact_sheet([[tile, tile]], [["a", "bbbb"]], tmp_path / "s.png", label_px=14)
    img = read_image(out)[..., :3]
    label_band = img[4 + 20:4 + 20 + 14]
    assert label_band.std() > 0.01  # text was drawn
    with pytest.raises(LookdevError):
        contact_sheet([[]], [[]], tmp_path / "e.png")


def test_a_two_lobe_preset_is_drawn_beside_its_one_lobe_look(tmp_path):
    """Issue #13: the gallery puts a preset with [scatter2] next to the same preset with one lobe."""
    from lookdev.io.preset import to_dict
    from lookdev.shading import used_lobes
    from lookdev.tools.gallery import gallery_entries, one_lobe

    two = preset_from_dict({**to_dict(_preset()), "name": "two",
                            "scatter2": {"distance": 12.0, "pre_tint": [1.0, 0.3, 0.1], "amount": 0.6}})
    entries = gallery_entries([_preset(), two])
    assert [lb for _, lb in entries] == ["probe", "two", "two 1 lobe"]
    single = entries[2][0]
    assert used_lobes({"f": single}) == 1 and single.values == one_lobe(two).values
    assert single.values == {**two.values, **{k: v for k, v in _preset().values.items() if k.startswith("scatter2.")}}
    with Rig(FAST) as rig:
        a, b = rig.render(two, 24)[0], rig.render(single, 24)[0]
    assert np.abs(a - b).max() > 1e-3    # the second lobe shows on the sheet
    out = gallery([two], tmp_path / "lobes.png", size=24, quality=FAST)
    assert read_image(out).shape[1] >= 48   # two tiles side by side

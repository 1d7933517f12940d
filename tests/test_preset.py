"""Preset loader: the spec's example loads, ranges are enforced, units convert, round trip is exact."""
import pytest

from lookdev.io.errors import LookdevError
from lookdev.io.preset import PARAMS, dumps, load_preset, preset_from_dict, save_preset, default_preset

SPEC = '''
format = "lookdev-material/1"
name = "grape-green"
description = "Green table grape, warm scatter, sharp wet reflection"
units = "mm"

[diffuse]
color = [0.30, 0.45, 0.10]
softening = 0.25
softening_distance = 0.4

[scatter]
distance = 6.0
pre_tint = [1.0, 0.85, 0.55]
post_tint = [1.0, 0.95, 0.75]
amount = 1.0
blend = 0.1

[gummi]
falloff = [0.10, 0.35, 1.10]
amount = 1.0

[reflection]
strength = 1.0
softness = 0.15
ior = 1.33

[specular]
strength = 0.05
roughness = 0.05
'''


def test_spec_example(tmp_path):
    f = tmp_path / "grape.toml"
    f.write_text(SPEC)
    p = load_preset(f)
    assert p.values["scatter.distance"] == 6.0
    assert p.values["gummi.falloff"] == (0.10, 0.35, 1.10)
    assert p.sections >= {"diffuse", "scatter", "gummi", "reflection", "specular"}


def test_missing_sections_switch_components_off():
    p = preset_from_dict({"format": "lookdev-material/1", "name": "plain", "diffuse": {"color": [0.5, 0.5, 0.5]}})
    assert p.values["scatter.amount"] == 0.0
    assert p.values["gummi.amount"] == 0.0
    assert p.values["reflection.strength"] == 0.0
    assert p.values["specular.strength"] == 0.0


@pytest.mark.parametrize("section,key,value", [
    ("diffuse", "color", [1.5, 0.2, 0.2]), ("diffuse", "softening", -0.1), ("scatter", "distance", -1.0),
    ("scatter", "blend", 2.0), ("reflection", "ior", 0.5), ("reflection", "softness", float("nan")),
    ("gummi", "falloff", [1.0, 1.0]), ("specular", "roughness", 0.0), ("scatter", "amount", "lots"),
])
def test_out_of_range_names_key_and_range(section, key, value):
    d = {"format": "lookdev-material/1", "name": "x", section: {key: value}}
    with pytest.raises(LookdevError) as e:
        preset_from_dict(d, "x.toml")
    assert e.value.key.startswith(f"{section}.{key}")
    assert "x.toml" in str(e.value)


def test_misspelt_key_suggests():
    with pytest.raises(LookdevError, match="did you mean 'distance'"):
        preset_from_dict({"format": "lookdev-material/1", "name": "x", "scatter": {"distnce": 2.0}})


def test_units_conversion():
    p = preset_from_dict({"format": "lookdev-material/1", "name": "x", "units": "cm",
                          "scatter": {"distance": 0.6}, "gummi": {"falloff": [1.0, 2.0, 3.0]}})
    mm = p.converted("mm")
    assert mm.values["scatter.distance"] == pytest.approx(6.0)
    assert mm.values["gummi.falloff"] == pytest.approx((0.1, 0.2, 0.3))


def test_round_trip_and_atomic_save(tmp_path):
    p = default_preset("generic")
    f = save_preset(p, tmp_path / "g.toml")
    q = load_preset(f)
    for spec in PARAMS:
        assert q.values[spec.key] == pytest.approx(p.values[spec.key])
    assert not list(tmp_path.glob(".*tmp*"))


def test_input_preset_never_overwritten(tmp_path):
    f = save_preset(default_preset("generic"), tmp_path / "g.toml")
    with pytest.raises(LookdevError, match="refusing to overwrite"):
        save_preset(default_preset("generic"), f, overwrite_inputs=(f,))


def test_generic_toml_is_the_default_preset():
    """materials/generic.toml (the fit's start) and default_preset() are one start written twice:
    every key equal, scatter.blend at the measured 0.9 (README, "The start's blend")."""
    from pathlib import Path

    g = load_preset(Path(__file__).resolve().parent.parent / "materials" / "generic.toml")
    d = default_preset("generic")
    assert g.sections == d.sections
    for spec in PARAMS:
        assert g.values[spec.key] == pytest.approx(d.values[spec.key]), spec.key
    assert g.values["scatter.blend"] == pytest.approx(0.9)

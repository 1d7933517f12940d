"""Property tests: any TOML either loads into a valid object or raises LookdevError — nothing else.

Documents are the valid base packet / preset with random edits (keys dropped, renamed or added,
values replaced by numbers incl. NaN/inf, strings, booleans, lists, tables), serialised with
tomli_w; plus random text. Loading must never raise anything but LookdevError.
"""
from __future__ import annotations

import copy
import math
import shutil
import tomllib
import warnings

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lookdev.io.errors import LookdevError

from .conftest import _preset_dict, read_toml

SETTINGS = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture,
                                                                            HealthCheck.too_slow])

scalars = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True), st.integers(-10**6, 10**6), st.booleans(),
    st.sampled_from([0, 1, -1, 0.0, 1e-30, 1e30, 179.0, 180.0, 100.0, 101.0, 3.0, 16.0, 0.5, -0.0]),
    st.text(max_size=12), st.sampled_from(["mm", "cm", "rect", "dome", "fit", "srgb", "lookdev-packet/1",
                                           "lookdev-material/1", "../x", "/abs", "photos/key.exr",
                                           "geometry/ball.ply", "food", "key"]),
)
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                        st.dictionaries(st.text(max_size=8), inner, max_size=4)),
                      max_leaves=8)
keys = st.sampled_from(["format", "name", "units", "description", "color", "distance", "amount", "intensity",
                        "position", "look_at", "up", "size", "kind", "file", "mask", "role", "camera", "lights",
                        "fov_y_deg", "mesh", "material", "transform", "objects", "photos", "diffuse", "scatter",
                        "gummi", "reflection", "specular", "coat", "primvars", "provenance", "exposure",
                        "direction", "pre_tint", "post_tint", "falloff", "ior", "softness", "strength"]) | st.text(max_size=8)


def _paths(d, prefix=()):
    """Every (path) to a value inside nested dicts/lists."""
    out = [prefix] if prefix else []
    if isinstance(d, dict):
        for k, v in d.items():
            out += _paths(v, prefix + (k,))
    elif isinstance(d, list):
        for i, v in enumerate(d):
            out += _paths(v, prefix + (i,))
    return out


@st.composite
def mutated(draw, base: dict):
    d = copy.deepcopy(base)
    for _ in range(draw(st.integers(1, 4))):
        paths = _paths(d)
        if not paths:
            break
        path = draw(st.sampled_from(paths))
        parent = d
        for k in path[:-1]:
            parent = parent[k]
        last = path[-1]
        op = draw(st.sampled_from(["replace", "replace", "drop", "rename", "add", "nudge"]))
        if op == "replace":
            parent[last] = draw(values)
        elif op == "drop":
            del parent[last]
        elif op == "rename" and isinstance(parent, dict):
            parent[draw(keys)] = parent.pop(last)
        elif op == "add" and isinstance(parent, dict):
            parent[draw(keys)] = draw(values)
        elif op == "nudge" and isinstance(parent[last], (int, float)) and not isinstance(parent[last], bool):
            parent[last] = parent[last] * draw(st.sampled_from([-1, 0, 1e6, -1e-9, math.nan, math.inf]))
    return d


def _dumps(d) -> str | None:
    import tomli_w

    try:
        text = tomli_w.dumps(d)
    except (TypeError, ValueError):  # a structure TOML cannot hold (e.g. mixed arrays in old tomli_w)
        return None
    tomllib.loads(text)  # what we write is TOML
    return text


def _load_or_lookdev_error(fn, *a):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        try:
            return fn(*a)
        except LookdevError as e:
            assert str(e) and "\n" not in str(e).strip(), repr(str(e))
            return None


# ----------------------------------------------------------------------------- presets


@SETTINGS
@given(mutated(_preset_dict()))
def test_preset_loader_total(tmp_path, data):
    from lookdev.io.preset import PARAMS, Preset, load_preset

    text = _dumps(data)
    if text is None:
        return
    f = tmp_path / "p.toml"
    f.write_text(text, "utf-8")
    p = _load_or_lookdev_error(load_preset, f)
    if p is not None:  # a valid object: every value finite and inside its documented range
        assert isinstance(p, Preset)
        for spec in PARAMS:
            v = p.values[spec.key]
            for x in (v if isinstance(v, tuple) else (v,)):
                assert math.isfinite(x) and spec.lo <= x <= spec.hi, (spec.key, x)


@SETTINGS
@given(st.one_of(st.text(max_size=200), st.binary(max_size=200).map(lambda b: b.decode("latin-1"))))
def test_preset_loader_random_text(tmp_path, text):
    from lookdev.io.preset import load_preset

    f = tmp_path / "p.toml"
    f.write_bytes(text.encode("utf-8", "replace"))
    _load_or_lookdev_error(load_preset, f)


# ----------------------------------------------------------------------------- packets


@pytest.fixture(scope="module")
def pk_dir(base, tmp_path_factory):
    d = tmp_path_factory.mktemp("prop") / "pk"
    shutil.copytree(base["packet"], d)
    return d


@SETTINGS
@given(data=st.data())
def test_packet_loader_total(pk_dir, base, data):
    from lookdev.io.packet import Packet, load_packet

    doc = data.draw(mutated(read_toml(base["packet"] / "packet.toml")))
    text = _dumps(doc)
    if text is None:
        return
    (pk_dir / "packet.toml").write_text(text, "utf-8")
    p = _load_or_lookdev_error(load_packet, pk_dir)
    if p is not None:
        assert isinstance(p, Packet) and p.objects and p.photos
        for ph in p.photos:
            assert ph.height > 0 and ph.width > 0 and ph.lights
            assert all(math.isfinite(x) for L in ph.lights for x in L.color + (L.intensity,))
            assert str(ph.file.resolve()).startswith(str(p.root))


@SETTINGS
@given(st.text(max_size=300))
def test_packet_loader_random_text(pk_dir, text):
    from lookdev.io.packet import load_packet

    (pk_dir / "packet.toml").write_bytes(text.encode("utf-8", "replace"))
    _load_or_lookdev_error(load_packet, pk_dir)


def test_error_with_a_newline_in_its_key_stays_one_line(tmp_path):
    """Found by test_preset_loader_total: a TOML key holding a newline made a two-line error."""
    from lookdev.io.preset import load_preset

    f = tmp_path / "p.toml"
    f.write_text('format = "lookdev-material/1"\nname = "x"\n[scatter]\n"a\\nb" = 1.0\n', "utf-8")
    with pytest.raises(LookdevError) as e:
        load_preset(f)
    assert "\n" not in str(e.value) and "a\\nb" in str(e.value)

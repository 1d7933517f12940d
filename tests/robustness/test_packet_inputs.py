"""Bad packets: every broken input is one error line naming the file and key (exit 2), or a warning.

Checked with ``lookdev packet check`` (loads the TOML, every path, mesh and image) in-process,
and a few with ``lookdev render``.
"""
from __future__ import annotations

import math
import os

import pytest

from .conftest import assert_check_fail, assert_error, edit_packet, run_cli, warnings_in


def check(packet):
    return run_cli(["packet", "check", packet])


def test_base_packet_is_valid(packet):
    rc, out, err = check(packet)
    assert rc == 0 and "robust-base" in out and "Traceback" not in err, (out, err)
    assert not warnings_in(err), err


@pytest.mark.parametrize("text, needle", [
    ('format = "lookdev-packet/1"\nname = "x\n', "malformed TOML"),
    ('format = "lookdev-packet/1"\n[[objects]\nname = "a"\n', "malformed TOML"),
    ('format = = 1', "malformed TOML"),
    ('[a]\nx=1\n[a]\nx=2\n', "malformed TOML"),
])
def test_malformed_toml(packet, text, needle):
    (packet / "packet.toml").write_text(text)
    rc, out, err = check(packet)
    assert_check_fail(rc, out, err, "packet.toml", needle, "line")


def test_not_utf8(packet):
    (packet / "packet.toml").write_bytes(b'format = "lookdev-packet/1"\nname = "\xff\xfe"\n')
    rc, out, err = check(packet)
    assert_check_fail(rc, out, err, "packet.toml", "UTF-8")


def test_missing_packet_toml(packet):
    (packet / "packet.toml").unlink()
    rc, out, err = check(packet)
    assert_check_fail(rc, out, err, "packet.toml", "not found")


@pytest.mark.parametrize("fmt", ["lookdev-packet/2", "lookdev-packet/0", "lookdev-material/1", "", 1])
def test_unknown_format(packet, fmt):
    edit_packet(packet, lambda d: d.update(format=fmt))
    rc, out, err = check(packet)
    assert_check_fail(rc, out, err, "packet.toml", ": format:")


def _set(path, value):
    """A mutator setting d[path...] = value; path items are keys or list indices."""
    def fn(d):
        cur = d
        for k in path[:-1]:
            cur = cur[k]
        cur[path[-1]] = value
    return fn


def _delete(path):
    def fn(d):
        cur = d
        for k in path[:-1]:
            cur = cur[k]
        del cur[path[-1]]
    return fn


def _rename(path, new):
    def fn(d):
        cur = d
        for k in path[:-1]:
            cur = cur[k]
        cur[new] = cur.pop(path[-1])
    return fn


L0 = ("photos", 0, "lights", 0)  # the rect key light
CAM = ("photos", 0, "camera")


@pytest.mark.parametrize("mut, key", [
    # missing keys
    (_delete(("format",)), "format"),
    (_delete(("name",)), "name"),
    (_delete(("objects",)), "objects"),
    (_delete(("photos",)), "photos"),
    (_delete(("objects", 0, "mesh")), "objects[0].mesh"),
    (_delete(("objects", 0, "material")), "objects[0].material"),
    (_delete(("photos", 0, "file")), "photos[0].file"),
    (_delete(("photos", 0, "role")), "photos[0].role"),
    (_delete(("photos", 0, "camera")), "photos[0].camera"),
    (_delete(("photos", 0, "lights")), "photos[0].lights"),
    (_delete(CAM + ("fov_y_deg",)), "photos[0].camera.fov_y_deg"),
    (_delete(L0 + ("intensity",)), "photos[0].lights[0].intensity"),
    (_delete(L0 + ("size",)), "photos[0].lights[0].size"),
    (_set(("photos", 0, "lights"), []), "photos[0].lights"),
    (_set(("objects",), []), "objects"),
    # misspelt keys (the right one is then missing; the wrong one is warned about)
    (_rename(("photos", 0, "colorspace"), "colourspace"), "photos[0].colorspace"),
    (_rename(("objects",), "object"), "objects"),
    (_rename(L0 + ("intensity",), "intensty"), "photos[0].lights[0].intensity"),
    (_rename(CAM + ("position",), "positon"), "photos[0].camera.position"),
    # wrong types
    (_set(("name",), 3), "name"),
    (_set(("name",), "Has Spaces"), "name"),
    (_set(("objects",), "ball"), "objects"),
    (_set(("objects", 0, "transform"), [1, 0, 0]), "objects[0].transform"),
    (_set(("objects", 0, "transform"), [[1, 0, 0, 0]] * 3 + [["a", 0, 0, 1]]), "objects[0].transform[3][0]"),
    (_set(("photos", 0, "camera"), 5), "photos[0].camera"),
    (_set(CAM + ("fov_y_deg",), "wide"), "photos[0].camera.fov_y_deg"),
    (_set(CAM + ("fov_y_deg",), True), "photos[0].camera.fov_y_deg"),
    (_set(CAM + ("position",), [0.0, 0.0]), "photos[0].camera.position"),
    (_set(CAM + ("position",), "0 0 60"), "photos[0].camera.position"),
    (_set(L0 + ("kind",), "spot"), "photos[0].lights[0].kind"),
    (_set(L0 + ("intensity",), "bright"), "photos[0].lights[0].intensity"),
    (_set(L0 + ("color",), [1, 1, "x"]), "photos[0].lights[0].color[2]"),
    (_set(("photos", 0, "role"), "train"), "photos[0].role"),
    (_set(("photos", 0, "role"), 1), "photos[0].role"),
    (_set(("photos", 0, "colorspace"), "rec2020"), "photos[0].colorspace"),
    (_set(("photos", 0, "exposure_uncertain"), "yes"), "photos[0].exposure_uncertain"),
    (_set(("photos", 0, "file"), 7), "photos[0].file"),
    (_set(("units",), "inch"), "units"),
    (_set(("scatter_groups",), [["nosuchslot"]]), "scatter_groups[0]"),
    # non-finite, negative, out of range
    (_set(L0 + ("intensity",), math.nan), "photos[0].lights[0].intensity"),
    (_set(L0 + ("intensity",), math.inf), "photos[0].lights[0].intensity"),
    (_set(L0 + ("intensity",), -3.0), "photos[0].lights[0].intensity"),
    (_set(L0 + ("color",), [1.0, -0.5, 1.0]), "photos[0].lights[0].color[1]"),
    (_set(L0 + ("position",), [math.inf, 0.0, 0.0]), "photos[0].lights[0].position[0]"),
    (_set(CAM + ("position",), [0.0, math.nan, 60.0]), "photos[0].camera.position[1]"),
    (_set(CAM + ("fov_y_deg",), 0.0), "photos[0].camera.fov_y_deg"),
    (_set(CAM + ("fov_y_deg",), 200.0), "photos[0].camera.fov_y_deg"),
    (_set(CAM + ("fov_y_deg",), -30.0), "photos[0].camera.fov_y_deg"),
    (_set(CAM + ("look_at",), [0.0, 0.0, 60.0]), "photos[0].camera.look_at"),
    (_set(CAM + ("up",), [0.0, 0.0, 1.0]), "photos[0].camera.up"),
    (_set(("photos", 0, "exposure"), 1e6), "photos[0].exposure"),
    (_set(("photos", 0, "exposure"), math.nan), "photos[0].exposure"),
    (_set(("objects", 0, "transform"), [[0, 0, 0, 0]] * 4), "objects[0].transform"),
    (_set(("objects", 0, "transform"), [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, math.inf], [0, 0, 0, 1]]),
     "objects[0].transform[2][3]"),
    # zero-size lights
    (_set(L0 + ("size",), [0.0, 0.0]), "photos[0].lights[0].size[0]"),
    (_set(L0 + ("size",), [20.0, -1.0]), "photos[0].lights[0].size[1]"),
    (lambda d: d["photos"][0]["lights"].append({"kind": "sphere", "position": [9.0, 9.0, 9.0], "size": [0.0],
                                                "intensity": 1.0}), "photos[0].lights[2].size[0]"),
    (lambda d: d["photos"][0]["lights"].append({"kind": "distant", "direction": [0.0, 0.0, 0.0], "intensity": 1.0}),
     "photos[0].lights[2].direction"),
    (_set(L0 + ("look_at",), [40.0, 40.0, 40.0]), "photos[0].lights[0].look_at"),
    # duplicates
    (lambda d: d["objects"].append(dict(d["objects"][0])), "objects[1].name"),
    (lambda d: d["photos"].append(dict(d["photos"][0])), "photos[2].name"),
])
def test_bad_packet_key(packet, mut, key):
    f = edit_packet(packet, mut)
    rc, out, err = check(packet)
    line = assert_check_fail(rc, out, err, str(f), f": {key}:")
    assert "Traceback" not in line


def test_unknown_keys_are_warnings_not_errors(packet):
    def mut(d):
        d["studio"] = "elsewhere"
        d["photos"][0]["lens"] = "50mm"
        d["photos"][0]["lights"][0]["gel"] = "CTO"
    edit_packet(packet, mut)
    rc, out, err = check(packet)
    assert rc == 0, err
    w = warnings_in(err)
    assert any("studio" in x for x in w) and any("photos[0].lens" in x for x in w)
    assert any("photos[0].lights[0].gel" in x for x in w)


def test_missing_units_is_a_warning(packet):
    edit_packet(packet, _delete(("units",)))
    rc, out, err = check(packet)
    assert rc == 0 and any("units" in w and "mm" in w for w in warnings_in(err)), err


# ----------------------------------------------------------------------------- paths that escape


@pytest.mark.parametrize("field, value", [
    (("objects", 0, "mesh"), "../outside.ply"),
    (("objects", 0, "mesh"), "geometry/../../outside.ply"),
    (("photos", 0, "file"), "/etc/passwd"),
    (("photos", 0, "file"), "C:/photos/key.exr"),
    (("photos", 0, "mask"), "../mask.png"),
    (("objects", 0, "mesh"), ""),
])
def test_paths_must_stay_inside(packet, field, value):
    (packet.parent / "outside.ply").write_bytes((packet / "geometry" / "ball.ply").read_bytes())
    f = edit_packet(packet, _set(field, value))
    rc, out, err = check(packet)
    key = f"{field[0]}[{field[1]}].{field[2]}"
    line = assert_check_fail(rc, out, err, str(f), key)
    assert any(w in line for w in ("leaves the packet", "absolute", "non-empty")), line


@pytest.mark.parametrize("which", ["mesh", "photo", "folder"])
def test_symlink_pointing_out(packet, which):
    outside = packet.parent / "elsewhere"
    outside.mkdir()
    (outside / "ball.ply").write_bytes((packet / "geometry" / "ball.ply").read_bytes())
    (outside / "key.exr").write_bytes((packet / "photos" / "key.exr").read_bytes())
    if which == "mesh":
        (packet / "geometry" / "ball.ply").unlink()
        os.symlink(outside / "ball.ply", packet / "geometry" / "ball.ply")
        key = "objects[0].mesh"
    elif which == "photo":
        (packet / "photos" / "key.exr").unlink()
        os.symlink(outside / "key.exr", packet / "photos" / "key.exr")
        key = "photos[0].file"
    else:  # a whole folder linked out
        os.symlink(outside, packet / "linked")
        edit_packet(packet, _set(("objects", 0, "mesh"), "linked/ball.ply"))
        key = "objects[0].mesh"
    rc, out, err = check(packet)
    line = assert_check_fail(rc, out, err, "packet.toml", key, "leaves the packet folder")


def test_symlink_inside_is_fine(packet):
    os.symlink(packet / "photos" / "key.exr", packet / "photos" / "alias.exr")
    edit_packet(packet, _set(("photos", 0, "file"), "photos/alias.exr"))
    rc, out, err = check(packet)
    assert rc == 0, err


def test_render_refuses_escaping_path(packet, presets, tmp_path):
    f = edit_packet(packet, _set(("objects", 0, "mesh"), "../../../../../../etc/hostname"))
    rc, out, err = run_cli(["render", packet, "--photo", "key", "--presets", presets, "-o", tmp_path / "r.exr",
                            "--quality", "draft"])
    assert_error(rc, err, str(f), "objects[0].mesh", "leaves the packet folder")
    assert not (tmp_path / "r.exr").exists()


def test_render_unknown_photo_and_missing_preset(packet, presets, tmp_path):
    rc, out, err = run_cli(["render", packet, "--photo", "nope", "--presets", presets, "-o", tmp_path / "r.exr"])
    assert_error(rc, err, "packet.toml", "photos", "nope")
    (presets / "food.toml").unlink()
    rc, out, err = run_cli(["render", packet, "--photo", "key", "--presets", presets, "-o", tmp_path / "r.exr"])
    assert_error(rc, err, "packet.toml", "objects.material", "food")
    rc, out, err = run_cli(["render", tmp_path / "no-such-packet", "--photo", "key", "--presets", presets,
                            "-o", tmp_path / "r.exr"])
    assert_error(rc, err, "no-such-packet", "does not exist")

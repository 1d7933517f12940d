"""Hard geometry and lighting: empty / degenerate / open meshes, a camera inside the food, a light
at the camera. Each is an error line, or renders a finite image with the documented warning."""
from __future__ import annotations

import numpy as np
import pytest

from .conftest import assert_check_fail, assert_error, edit_packet, exr_finite, run_cli, warnings_in


def render(packet, presets, out, photo="key"):
    # transparent: RGB is the food alone (the dome behind it would make every max() > 0)
    return run_cli(["render", packet, "--photo", photo, "--presets", presets, "-o", out, "--quality", "draft",
                    "--background", "transparent"])


def _ply(path, vertices, faces):
    import trimesh

    trimesh.Trimesh(np.asarray(vertices, float), np.asarray(faces, int), process=False).export(path)


def _ascii_ply(n_vertices: int, vertex_lines: str, faces: list[str] | None) -> str:
    """A hand-written ASCII PLY (x y z floats; faces as 'count i j k' lines, None: no face
    element), so the malformed cases below differ only in what they break."""
    head = f"ply\nformat ascii 1.0\nelement vertex {n_vertices}\nproperty float x\nproperty float y\nproperty float z\n"
    if faces is not None:
        head += f"element face {len(faces)}\nproperty list uchar int vertex_indices\n"
    return head + "end_header\n" + vertex_lines + "".join(f + "\n" for f in faces or [])


EMPTY_PLY = _ascii_ply(0, "", []).encode()
TRIANGLE = "0 0 0\n1 0 0\n0 1 0\n"


@pytest.mark.parametrize("kind, needle", [
    ("empty", "mesh is empty (no triangles)"),
    ("zero-bytes", "cannot read mesh: Not a ply file"),  # the reader's own reason (trimesh)
    ("no-faces", "mesh is empty (no triangles)"),
    ("degenerate-only", "degenerate"),
    ("garbage", "cannot read mesh: PLY is unexpected length"),  # 99999999 vertices declared, 2 bytes follow
    ("nan-vertex", "non-finite vertex positions"),
    ("bad-index", "face indices out of range"),
])
def test_bad_meshes(packet, kind, needle):
    m = packet / "geometry" / "ball.ply"
    if kind == "empty":
        m.write_bytes(EMPTY_PLY)
    elif kind == "zero-bytes":
        m.write_bytes(b"")
    elif kind == "no-faces":
        m.write_text(_ascii_ply(3, TRIANGLE, None))
    elif kind == "degenerate-only":
        _ply(m, [[0, 0, 0], [1, 1, 1], [2, 2, 2], [0, 0, 0]], [[0, 1, 2], [0, 0, 3]])
    elif kind == "garbage":
        m.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 99999999\nproperty float x\nend_header\n\x00\x01")
    elif kind == "nan-vertex":
        m.write_text(_ascii_ply(3, "0 0 0\nnan 0 0\n0 1 0\n", ["3 0 1 2"]))
    elif kind == "bad-index":
        m.write_text(_ascii_ply(3, TRIANGLE, ["3 0 1 7"]))
    rc, out, err = run_cli(["packet", "check", packet])
    line = assert_check_fail(rc, out, err, "ball.ply", "objects[0].mesh")
    assert needle, kind  # every case names the problem it hit
    assert needle in line, (needle, line)


def test_render_with_empty_mesh_is_one_error(packet, presets, tmp_path):
    (packet / "geometry" / "ball.ply").write_bytes(EMPTY_PLY)
    rc, out, err = render(packet, presets, tmp_path / "r.exr")
    assert_error(rc, err, "ball.ply", "objects[0].mesh", "empty")
    assert not (tmp_path / "r.exr").exists()


def test_degenerate_triangles_among_good_ones_render_finite(packet, presets, tmp_path):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=1, radius=10.0)
    v = np.concatenate([s.vertices, [[0.0, 0.0, 10.0], [0.0, 0.0, 10.0]]])
    n = len(s.vertices)
    f = np.concatenate([s.faces, [[0, 0, 1], [n, n + 1, n], [2, 2, 2], [0, 1, 1]]])  # zero-area faces
    _ply(packet / "geometry" / "ball.ply", v, f)
    rc, out, err = render(packet, presets, tmp_path / "r.exr")
    assert rc == 0 and "Traceback" not in err, err
    img = exr_finite(tmp_path / "r.exr")
    assert img.max() > 0


def test_open_mesh_in_translucent_slot_warns_and_renders(packet, presets, tmp_path):
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=1, radius=10.0)
    keep = s.triangles_center[:, 2] > -6.0  # cut the back cap off: a bowl, not watertight
    _ply(packet / "geometry" / "ball.ply", s.vertices, s.faces[keep])
    rc, out, err = run_cli(["packet", "check", packet])
    assert rc == 0 and "no (visibility only)" in out, (out, err)
    rc, out, err = render(packet, presets, tmp_path / "r.exr")
    assert rc == 0, err
    w = warnings_in(err)
    assert any("translucent slot 'food'" in x and "open mesh" in x and "ball.ply" in x for x in w), err
    assert exr_finite(tmp_path / "r.exr").max() > 0


def test_camera_inside_the_object(packet, presets, tmp_path):
    def mut(d):
        d["photos"][0]["camera"].update(position=[0.0, 0.0, 2.0], look_at=[0.0, 0.0, -5.0])
    edit_packet(packet, mut)
    rc, out, err = render(packet, presets, tmp_path / "r.exr")
    assert rc == 0 and "Traceback" not in err, err
    exr_finite(tmp_path / "r.exr")


def test_light_at_the_camera_warns(packet, presets, tmp_path):
    def mut(d):
        L = d["photos"][0]["lights"][0]
        L["position"] = list(d["photos"][0]["camera"]["position"])
    f = edit_packet(packet, mut)
    rc, out, err = render(packet, presets, tmp_path / "r.exr")
    assert rc == 0, err
    w = warnings_in(err)
    assert any(str(f) in x and "photos[0].lights[0].position" in x and "at the camera" in x for x in w), err
    img = exr_finite(tmp_path / "r.exr")
    assert img.max() > 0


def test_light_inside_the_object_and_black_lights(packet, presets, tmp_path):
    def mut(d):
        L = d["photos"][0]["lights"]
        L[0]["position"] = [0.0, 0.0, 0.0]
        L[0]["look_at"] = [0.0, 0.0, 10.0]
        L[1]["intensity"] = 0.0
    edit_packet(packet, mut)
    rc, out, err = render(packet, presets, tmp_path / "r.exr")
    assert rc == 0 and "Traceback" not in err, err
    exr_finite(tmp_path / "r.exr")

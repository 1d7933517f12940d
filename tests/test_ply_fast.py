"""io.ply's fast PLY path: the same arrays as trimesh where it applies, trimesh everywhere else."""
from pathlib import Path

import numpy as np
import pytest
import trimesh

from lookdev.geometry.scene import build_scene
from lookdev.io.errors import LookdevError
from lookdev.io.ply import read_simple_ply

ROOT = Path(__file__).resolve().parent.parent


class _Obj:
    def __init__(self, mesh):
        self.name, self.mesh, self.slot, self.transform = "m", str(mesh), "m", None


def _trimesh_arrays(path):
    m = trimesh.load(str(path), force="mesh", process=False)
    return np.asarray(m.vertices, np.float64), np.asarray(m.faces, np.int64)


@pytest.mark.parametrize("rel", ["potato-sphere/geometry/potato.ply", "opaque-validation/geometry/matte-block.ply",
                                 "opaque-validation/geometry/board.ply"])
def test_reference_meshes_read_as_trimesh_reads_them(rel):
    path = ROOT / "references" / rel
    got = read_simple_ply(path)
    assert got is not None   # the reference packets' meshes take the fast path
    want = _trimesh_arrays(path)
    for g, w in zip(got, want):
        assert g.dtype == w.dtype and np.array_equal(g, w)


def test_big_endian_and_double_vertices(tmp_path):
    """A hand-written big-endian PLY with double vertices: exact values, trimesh agrees."""
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0.5], [1, 1, 0.25]], np.float64) + 1 / 3
    f = np.array([[0, 1, 2], [1, 3, 2]])
    head = (b"ply\nformat binary_big_endian 1.0\ncomment x\nelement vertex 4\nproperty double x\n"
            b"property double y\nproperty double z\nelement face 2\nproperty list uchar uint vertex_indices\nend_header\n")
    body = v.astype(">f8").tobytes() + b"".join(np.uint8(3).tobytes() + r.astype(">u4").tobytes() for r in f)
    p = tmp_path / "be.ply"
    p.write_bytes(head + body)
    got = read_simple_ply(p)
    assert got is not None and np.array_equal(got[0], v) and np.array_equal(got[1], f)
    want = _trimesh_arrays(p)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


def test_other_files_fall_back_to_trimesh(tmp_path):
    """ASCII, quads, extra vertex properties (a primvar), truncated data: None here, and the
    scene still loads them through trimesh (the primvar survives, the truncated file is an error)."""
    box = trimesh.creation.box()
    ascii_p = tmp_path / "a.ply"
    ascii_p.write_bytes(trimesh.exchange.ply.export_ply(box, encoding="ascii"))
    assert read_simple_ply(ascii_p) is None
    assert len(build_scene([_Obj(ascii_p)]).objects[0].faces) == 12

    quad = tmp_path / "q.ply"
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
            b"property float z\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n")
    quad.write_bytes(head + np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], "<f4").tobytes()
                     + np.uint8(4).tobytes() + np.arange(4, dtype="<i4").tobytes())
    assert read_simple_ply(quad) is None
    assert len(build_scene([_Obj(quad)]).objects[0].faces) == 2   # trimesh triangulates it

    pv = tmp_path / "pv.ply"
    head = (b"ply\nformat binary_little_endian 1.0\nelement vertex 3\nproperty float x\nproperty float y\n"
            b"property float z\nproperty float wet\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n")
    pv.write_bytes(head + np.array([[0, 0, 0, 0.1], [1, 0, 0, 0.2], [0, 1, 0, 0.3]], "<f4").tobytes()
                   + np.uint8(3).tobytes() + np.arange(3, dtype="<i4").tobytes())
    assert read_simple_ply(pv) is None
    np.testing.assert_allclose(build_scene([_Obj(pv)]).objects[0].primvars["wet"], [0.1, 0.2, 0.3], rtol=1e-6)

    src = (ROOT / "references" / "potato-sphere" / "geometry" / "potato.ply").read_bytes()
    cut = tmp_path / "cut.ply"
    cut.write_bytes(src[:-7])
    assert read_simple_ply(cut) is None
    with pytest.raises(LookdevError):
        build_scene([_Obj(cut)])

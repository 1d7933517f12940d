"""Closed-mesh detection and vertex welding against trimesh, an independent implementation."""
import numpy as np
import pytest
import trimesh

from lookdev.geometry.scene import _is_closed, _weld_index


def _cases():
    box = trimesh.creation.box((2.0, 3.0, 4.0))
    sphere = trimesh.creation.icosphere(3)
    holed = trimesh.Trimesh(sphere.vertices, sphere.faces[1:], process=False)       # one face missing
    flipped = sphere.faces.copy()
    flipped[0] = flipped[0, ::-1]                                                    # inconsistent winding
    # a UV seam: the box's faces with every corner its own vertex (welding makes it closed again)
    split = trimesh.Trimesh(box.vertices[box.faces].reshape(-1, 3), np.arange(len(box.faces) * 3).reshape(-1, 3),
                            process=False)
    plane = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], [[0, 1, 2], [0, 2, 3]], process=False)
    # two closed tetrahedra sharing one edge: that edge has four faces, two each way
    tv = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
    tf = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    tet = trimesh.Trimesh(tv, tf, process=False)
    assert tet.is_watertight and tet.is_winding_consistent
    tv2 = np.array([[0, 0, 0], [1, 0, 0], [0, -1, 0], [0, 0, -1]], float)   # shares the edge 0-1
    bowtie = trimesh.Trimesh(np.r_[tv, tv2], np.r_[tf, tf + 4], process=False)
    doubled = trimesh.Trimesh(sphere.vertices, np.r_[sphere.faces, sphere.faces[:1]], process=False)
    return {"box": (box, True), "sphere": (sphere, True), "holed": (holed, False),
            "flipped": (trimesh.Trimesh(sphere.vertices, flipped, process=False), False),
            "seamed box": (split, True), "plane": (plane, False), "tetrahedron": (tet, True),
            "edge with four faces": (bowtie, False), "a face twice": (doubled, False)}


@pytest.mark.parametrize("name", list(_cases()))
def test_is_closed_matches_trimesh(name):
    mesh, expected = _cases()[name]
    welded = trimesh.Trimesh(mesh.vertices, mesh.faces, process=True)   # trimesh merges coincident vertices
    assert (welded.is_watertight and welded.is_winding_consistent) == expected
    assert _is_closed(np.asarray(mesh.vertices), np.asarray(mesh.faces)) == expected


def test_weld_index_groups_exactly_equal_positions():
    rng = np.random.default_rng(0)
    base = rng.normal(size=(200, 3))
    idx = rng.integers(0, 200, size=1000)
    v = base[idx]
    w = _weld_index(v)
    # the same id exactly when the same position, ids dense 0..U-1 in np.unique's order
    _, ref = np.unique(v, axis=0, return_inverse=True)
    assert np.array_equal(w, ref.reshape(-1))
    assert len(_weld_index(np.zeros((0, 3)))) == 0

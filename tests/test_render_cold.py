"""The cold ``lookdev render`` process (issue #14, third pass): speed settings that must not
change what is rendered.

* ``lookdev render`` stops numpy asking for transparent huge pages on its large arrays (on
  this project's VMs each fresh 2 MB page cost more kernel time than the whole render's
  numpy work), unless the user set numpy's own switch ``NUMPY_MADVISE_HUGEPAGE``.
"""
import pytest

try:
    from numpy._core.multiarray import _set_madvise_hugepage
except ImportError:   # numpy < 2
    from numpy.core.multiarray import _set_madvise_hugepage

from lookdev.cli import _numpy_small_pages
from lookdev.cli import main as cli_main


@pytest.fixture()
def hugepages_on():
    """numpy's huge-page flag set to on for the test, restored after it."""
    before = _set_madvise_hugepage(True)
    yield
    _set_madvise_hugepage(before)


def test_render_command_turns_numpy_huge_pages_off(tmp_path, hugepages_on, monkeypatch, capsys):
    monkeypatch.delenv("NUMPY_MADVISE_HUGEPAGE", raising=False)
    # the switch comes first in the command, so a packet that does not exist shows it without
    # the cost of a render (it ends with the usual one-line error, status 2)
    assert cli_main(["render", str(tmp_path / "no-packet"), "--photo", "p", "-o", str(tmp_path / "out.exr")]) == 2
    assert "lookdev: error:" in capsys.readouterr().err
    assert _set_madvise_hugepage(True) is False   # the render process runs with small pages


def test_users_numpy_switch_wins(hugepages_on, monkeypatch):
    monkeypatch.setenv("NUMPY_MADVISE_HUGEPAGE", "1")
    _numpy_small_pages()
    assert _set_madvise_hugepage(True) is True
    monkeypatch.delenv("NUMPY_MADVISE_HUGEPAGE")
    _numpy_small_pages()
    assert _set_madvise_hugepage(True) is False


def test_mesh_without_transform_loads_as_the_identity_product(tmp_path):
    """The load skips the product with an identity transform; the vertices are the same bits the
    homogeneous product [v, 1] @ I.T / w gives (signed zeros included: it turns -0.0 into +0.0)."""
    import numpy as np
    import trimesh

    from lookdev.geometry.scene import build_scene

    m = trimesh.creation.icosphere(1, radius=2.0)
    v = np.asarray(m.vertices, np.float64).copy()
    v[np.abs(v) < 1e-9] = -0.0            # exact -0.0 coordinates, the case a shortcut could get wrong
    trimesh.Trimesh(v, m.faces, process=False).export(tmp_path / "m.ply")
    v = v.astype(np.float32).astype(np.float64)   # what the file holds (trimesh writes float32)

    class Obj:
        name, slot, mesh = "m", "m", str(tmp_path / "m.ply")

        def __init__(self, transform):
            self.transform = transform

    vh = np.concatenate([v, np.ones((len(v), 1))], axis=1) @ np.eye(4).T
    want = (vh[:, :3] / vh[:, 3:4]).astype(np.float32)
    assert np.signbit(v).any() and not np.signbit(want[v == 0]).any()
    rows = lambda a: set(r.tobytes() for r in a)  # noqa: E731  (the load orders / splits vertices its own way)
    for transform in (None, np.eye(4).tolist()):
        got = build_scene([Obj(transform)]).objects[0].vertices
        assert rows(got) == rows(want)
    shifted = build_scene([Obj([[1, 0, 0, 0.5], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])]).objects[0].vertices
    assert rows(shifted) == rows((v + [0.5, 0, 0]).astype(np.float32))   # the general path still runs

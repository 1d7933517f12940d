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
from lookdev.extras.synth import sphere_packet
from lookdev.io.preset import preset_from_dict, save_preset


@pytest.fixture()
def hugepages_on():
    """numpy's huge-page flag set to on for the test, restored after it."""
    before = _set_madvise_hugepage(True)
    yield
    _set_madvise_hugepage(before)


def test_render_command_turns_numpy_huge_pages_off(tmp_path, hugepages_on, monkeypatch):
    monkeypatch.delenv("NUMPY_MADVISE_HUGEPAGE", raising=False)
    pk = sphere_packet(tmp_path / "pk", size=(16, 16), subdivisions=2,
                       lights=[{"kind": "distant", "direction": [-0.5, -0.5, -1.0], "color": [1.0, 1.0, 1.0],
                                "intensity": 3.0}])
    save_preset(preset_from_dict({"format": "lookdev-material/1", "name": "food",
                                  "diffuse": {"color": [0.7, 0.5, 0.3]}}), tmp_path / "food.toml")
    assert cli_main(["render", str(pk), "--photo", "photo-0", "--bind", f"food={tmp_path / 'food.toml'}",
                     "-o", str(tmp_path / "out.exr"), "--quality", "draft"]) == 0
    assert (tmp_path / "out.exr").is_file()
    assert _set_madvise_hugepage(True) is False   # the render process ran with small pages


def test_users_numpy_switch_wins(hugepages_on, monkeypatch):
    monkeypatch.setenv("NUMPY_MADVISE_HUGEPAGE", "1")
    _numpy_small_pages()
    assert _set_madvise_hugepage(True) is True
    monkeypatch.delenv("NUMPY_MADVISE_HUGEPAGE")
    _numpy_small_pages()
    assert _set_madvise_hugepage(True) is False

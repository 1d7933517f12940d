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

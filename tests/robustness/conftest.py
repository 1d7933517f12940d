"""Fixtures of the robustness suite: one valid base packet, copied per test and then broken.

The base packet is tiny (24x24 photos, an icosphere of subdivision 1, 80 triangles) so the
in-process CLI runs take a fraction of a second once JAX has compiled the shading once.
Its photos are lookdev's own draft render of the ``food`` preset, so fits start near a truth.
"""
from __future__ import annotations

import contextlib
import io
import os
import shutil
import subprocess
import tomllib
import warnings
from pathlib import Path

import numpy as np
import pytest

os.environ.setdefault("JAX_PLATFORMS", "cpu")

REPO = Path(__file__).resolve().parents[2]
LOOKDEV = REPO / ".venv" / "bin" / "lookdev"
SIZE = (24, 24)


def _preset_dict(name="food", **over):
    d = {
        "format": "lookdev-material/1", "name": name, "units": "mm", "description": "robustness base preset",
        "diffuse": {"color": [0.6, 0.35, 0.2], "softening": 0.2, "softening_distance": 0.5},
        "scatter": {"distance": 2.0, "pre_tint": [1.0, 0.8, 0.6], "post_tint": [1.0, 0.9, 0.8], "amount": 1.0, "blend": 0.2},
        "gummi": {"falloff": [0.3, 0.5, 0.8], "amount": 0.5},
        "reflection": {"strength": 1.0, "softness": 0.2, "ior": 1.33},
        "specular": {"strength": 0.05, "roughness": 0.1},
    }
    d.update(over)
    return d


def write_toml(path: Path, data: dict) -> Path:
    import tomli_w

    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(tomli_w.dumps(data), "utf-8")
    return path


def read_toml(path: Path) -> dict:
    return tomllib.loads(Path(path).read_text("utf-8"))


def edit_packet(folder: Path, fn) -> Path:
    """Load folder/packet.toml, let ``fn(dict)`` mutate it, write it back (tomli_w)."""
    f = Path(folder) / "packet.toml"
    d = read_toml(f)
    fn(d)
    write_toml(f, d)
    return f


def _build_base(root: Path) -> dict:
    import trimesh

    from lookdev.io.preset import load_preset
    from lookdev.tools.rendering import render
    from lookdev.io.images import write_exr, write_png
    from lookdev.extras.synth import SynthObject, SynthPhoto, write_packet

    presets = root / "presets"
    write_toml(presets / "food.toml", _preset_dict())
    mesh = trimesh.creation.icosphere(subdivisions=1, radius=10.0)
    cam = {"position": [0.0, 0.0, 60.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0}
    cam_b = {"position": [30.0, 10.0, 50.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0}
    lights = [{"kind": "rect", "position": [40.0, 40.0, 40.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
               "size": [20.0, 20.0], "color": [1.0, 1.0, 1.0], "intensity": 8.0},
              {"kind": "dome", "color": [1.0, 1.0, 1.0], "intensity": 0.1}]
    mask = np.zeros(SIZE, bool)
    mask[4:20, 4:20] = True
    pk = root / "base"
    write_packet(pk, "robust-base", [SynthObject("ball", mesh, "food")],
                 [SynthPhoto("key", cam, lights, size=SIZE, role="fit", mask=mask),
                  SynthPhoto("side", cam_b, lights, size=SIZE, role="holdout")],
                 description="robustness base packet")
    pre = {"food": load_preset(presets / "food.toml")}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for ph in ("key", "side"):  # photos = lookdev's own draft render (a reachable target)
            img = render(pk, ph, pre, quality="draft").picture()
            write_exr(pk / "photos" / f"{ph}.exr", img)
    return {"packet": pk, "presets": presets, "preset": presets / "food.toml"}


@pytest.fixture(scope="session")
def base(tmp_path_factory):
    """The valid base packet (never mutate it: use ``packet``)."""
    return _build_base(tmp_path_factory.mktemp("robust-base"))


@pytest.fixture
def packet(base, tmp_path) -> Path:
    """A private copy of the base packet to break."""
    dst = tmp_path / "pk"
    shutil.copytree(base["packet"], dst, symlinks=True)
    return dst


@pytest.fixture
def presets(base, tmp_path) -> Path:
    dst = tmp_path / "presets"
    shutil.copytree(base["presets"], dst)
    return dst


@pytest.fixture(scope="session")
def xla_cache(tmp_path_factory) -> Path:
    """A persistent XLA cache for the subprocess runs (they compile the same programs): the suite's
    shared one (tests/conftest.py) when set, else a private one."""
    shared = os.environ.get("JAX_COMPILATION_CACHE_DIR")
    return Path(shared) if shared else tmp_path_factory.mktemp("xla-cache")


def run_cli(argv: list[str]) -> tuple[int, str, str]:
    """``lookdev ARGV`` in this process: (exit status, stdout, stderr). LookdevWarnings always shown."""
    from lookdev.cli import main
    from lookdev.io.errors import LookdevWarning

    out, err = io.StringIO(), io.StringIO()
    with warnings.catch_warnings(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        warnings.simplefilter("always", LookdevWarning)
        try:
            rc = main([str(a) for a in argv])
        except SystemExit as e:  # argparse usage errors
            rc = e.code if isinstance(e.code, int) else 2
    return rc, out.getvalue(), err.getvalue()


def run_lookdev(argv: list[str], xla_cache: Path | None = None, timeout: float = 600, **kw) -> subprocess.CompletedProcess:
    """The installed ``.venv/bin/lookdev`` in a subprocess (what a user runs)."""
    env = dict(os.environ, JAX_PLATFORMS="cpu", COLUMNS="200")
    if xla_cache is not None:
        env.update(JAX_COMPILATION_CACHE_DIR=str(xla_cache),
                   JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0"))
    return subprocess.run([str(LOOKDEV), *map(str, argv)], capture_output=True, text=True, env=env,
                          timeout=timeout, **kw)


def assert_error(rc: int, err: str, *needles: str) -> str:
    """Exit 2, exactly one 'lookdev: error:' line, naming every needle (file, key), no traceback."""
    assert "Traceback" not in err, err
    lines = [ln for ln in err.splitlines() if ln.startswith("lookdev: error:")]
    assert rc == 2, (rc, err)
    assert len(lines) == 1, err
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def assert_check_fail(rc: int, out: str, err: str, *needles: str) -> str:
    """`packet check` / `presets check` on a bad input: exit 2, one FAIL line on stderr naming the needles."""
    assert "Traceback" not in err + out, err + out
    assert rc == 2, (rc, out, err)
    lines = [ln for ln in err.splitlines() if ln.startswith("FAIL")]
    assert len(lines) == 1, (out, err)
    for n in needles:
        assert n in lines[0], (n, lines[0])
    return lines[0]


def warnings_in(err: str) -> list[str]:
    return [ln for ln in err.splitlines() if ln.startswith("lookdev: warning:")]


def exr_finite(path: Path) -> np.ndarray:
    from lookdev.io.images import read_image

    img = read_image(path)
    assert np.all(np.isfinite(img)), f"{path} has non-finite pixels"
    return img[..., :3]   # RGB (the render's EXR is RGBA, A = coverage)

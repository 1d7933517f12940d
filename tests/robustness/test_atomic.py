"""Interrupted runs: a kill -9 during `fit` or `report` leaves only complete files; a rerun finishes.
Inputs are never overwritten. Also: real `.venv/bin/lookdev` subprocesses print no traceback."""
from __future__ import annotations

import json
import re
import shutil
import signal
import subprocess
import time
import tomllib

import pytest

from .conftest import LOOKDEV, assert_error, edit_packet, run_cli, run_lookdev

# atomic.atomic_path's temporary names: ".STEM.RANDOM.tmp.EXT" (left behind only by a kill -9)
TEMP = re.compile(r"^\.[^/]*\.tmp(\.[A-Za-z0-9]+)?$")


def assert_complete(folder):
    """Every file under ``folder`` is whole: TOML loads, JSON parses, PNG/EXR decode. Temps are the documented kind."""
    import OpenImageIO as oiio

    n = 0
    for f in sorted(p for p in folder.rglob("*") if p.is_file()):
        if TEMP.match(f.name):
            continue  # an unfinished atomic write: never renamed, never read
        n += 1
        suffix = f.suffix.lower()
        if suffix == ".toml":
            tomllib.loads(f.read_text("utf-8"))
        elif suffix == ".json":
            json.loads(f.read_text("utf-8"))
        elif suffix in (".png", ".exr"):
            inp = oiio.ImageInput.open(str(f))
            assert inp is not None, (f, oiio.geterror())
            spec = inp.spec()
            px = inp.read_image(0, 0, 0, spec.nchannels, "float")
            err = inp.geterror()
            inp.close()
            assert px is not None and not err, (f, err)
        elif suffix == ".html":
            assert f.read_text("utf-8").rstrip().endswith("</html>"), f
    for p in folder.rglob("*"):
        assert p.is_dir() or p.is_file(), p
        assert not p.name.startswith(".") or p.is_dir() or TEMP.match(p.name) or p.parent.name == ".cache", p
    return n


def _env(xla_cache):
    import os

    return dict(os.environ, JAX_PLATFORMS="cpu", JAX_COMPILATION_CACHE_DIR=str(xla_cache),
                JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS=os.environ.get("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0"))


def _kill_when(argv, xla_cache, out, delay=None, first_file=None, limit=600):
    """Start lookdev; SIGKILL it after ``delay`` s, or as soon as a file matching the glob ``first_file``
    lands in ``out``. Returns seconds run."""
    p = subprocess.Popen([str(LOOKDEV), *map(str, argv)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                         env=_env(xla_cache))
    t0 = time.monotonic()
    try:
        while p.poll() is None and time.monotonic() - t0 < limit:
            if delay is not None and time.monotonic() - t0 >= delay:
                break
            if first_file and out.exists() and any(not q.name.startswith(".") for q in out.glob(first_file)):
                break
            time.sleep(0.005)
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
        p.wait()
    return time.monotonic() - t0


@pytest.mark.parametrize("command", ["fit", "report"])
def test_kill_9_leaves_only_complete_files_and_a_rerun_finishes(base, tmp_path, xla_cache, command):
    out = tmp_path / "out"
    if command == "fit":
        argv = ["fit", base["packet"], "--preset", base["preset"], "-o", out, "--max-steps", "3", "--resolution", "0.5"]
        ok = (0, 1)  # 1: did not converge in 3 steps (best parameters still written)
        watch = "*.toml"  # presets land first, then the PNGs, fit.json last
    else:
        argv = ["report", base["packet"], "--presets", base["presets"], "-o", out, "--quality", "draft",
                "--resolution", "0.5"]
        ok = (0, 1)  # 1: a photo over the threshold
        watch = "images/*/*.png"  # the first rendered image; cache, report.json and index.html follow
    # killed early (while loading), then the moment the first output file lands (mid-write: the
    # other presets, images and fit.json / report.json are being written)
    for how in ({"delay": 3.0}, {"first_file": watch}):
        _kill_when(argv, xla_cache, out, **how)
        if out.exists():
            assert_complete(out)
    r = run_lookdev(argv, xla_cache)  # the rerun continues over whatever was left
    assert r.returncode in ok and "Traceback" not in r.stderr, r.stderr[-3000:]
    n = assert_complete(out)
    if command == "fit":
        json.loads((out / "fit.json").read_text())
        tomllib.loads((out / "food.toml").read_text())
    else:
        assert json.loads((out / "report.json").read_text())["summary"]["photos"] == 2
        assert (out / "index.html").is_file()
    assert n > 3


def test_fit_never_overwrites_its_start_preset(base, tmp_path):
    d = tmp_path / "lib"
    d.mkdir()
    start = d / "food.toml"
    shutil.copy(base["preset"], start)
    before = start.read_bytes()
    rc, out, err = run_cli(["fit", base["packet"], "--preset", start, "-o", d, "--max-steps", "1"])
    assert_error(rc, err, "food.toml", "overwrite")
    assert start.read_bytes() == before and sorted(p.name for p in d.iterdir()) == ["food.toml"]
    # the same through a bound start and a relative / dotted spelling of the folder
    rc, out, err = run_cli(["fit", base["packet"], "--preset", base["preset"], "--bind", f"food={start}",
                            "-o", d / ".." / "lib", "--max-steps", "1"])
    assert_error(rc, err, "food.toml")
    assert start.read_bytes() == before


def test_render_never_overwrites_an_input(packet, presets, tmp_path):
    pre = presets / "food.toml"
    photo = packet / "photos" / "key.exr"
    b_pre, b_photo = pre.read_bytes(), photo.read_bytes()
    for target in (["-o", pre], ["-o", photo], ["-o", tmp_path / "ok.exr", "--png", pre]):
        rc, out, err = run_cli(["render", packet, "--photo", "key", "--presets", presets, *target, "--quality", "draft"])
        assert_error(rc, err, "overwrite")
    assert pre.read_bytes() == b_pre and photo.read_bytes() == b_photo


def test_subprocess_errors_have_no_traceback(packet, tmp_path, base):
    """The real console script: one 'lookdev: error:' line naming file and key, exit 2."""
    f = edit_packet(packet, lambda d: d["photos"][0]["lights"][0].update(intensity=float("nan")))
    cases = [
        (["render", packet, "--photo", "key", "--presets", base["presets"], "-o", tmp_path / "r.exr"],
         [str(f), "photos[0].lights[0].intensity"]),
        (["fit", packet, "--preset", base["preset"], "-o", tmp_path / "fit"], [str(f), "intensity"]),
        (["render", packet, "--photo", "key", "-o", tmp_path / "r.exr", "--resolution", "-2"], ["--resolution"]),
        (["presets", "check", packet / "packet.toml"], []),
        (["report", tmp_path / "nothing-here", "--presets", base["presets"], "-o", tmp_path / "rep"], ["nothing-here"]),
        (["variants", tmp_path / "none.toml", "--to", "rotten", "-o", tmp_path / "v"], ["none.toml"]),
    ]
    for argv, needles in cases:
        r = run_lookdev(argv)
        assert r.returncode == 2 and "Traceback" not in r.stderr + r.stdout, (argv, r.stderr[-2000:])
        if argv[:2] == ["presets", "check"]:
            assert r.stderr.startswith("FAIL") and "format" in r.stderr
            continue
        assert_error(r.returncode, r.stderr, *needles)
    r = run_lookdev(["packet", "check", packet])
    assert r.returncode == 2 and "Traceback" not in r.stderr and "photos[0].lights[0].intensity" in r.stderr, r.stderr

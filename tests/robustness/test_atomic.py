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

# Loaded by the killed `lookdev` through PYTHONPATH (Python imports `sitecustomize` at start-up). An
# audit hook sees every os.rename / os.replace before it happens; on the first rename of an atomic
# temporary (".NAME...tmp...") onto a path matching the glob STOP_AT, it records (temp, final) and
# stops the process (SIGSTOP). The library code runs unchanged: the test only chooses the moment.
_STOP_HOOK = '''
import fnmatch, os, signal, sys

_pat, _root, _note = (os.environ.get(k) for k in ("LOOKDEV_TEST_STOP_AT", "LOOKDEV_TEST_OUT", "LOOKDEV_TEST_NOTE"))


def _hook(event, args):
    if event != "os.rename" or not _pat:
        return
    src, dst = (os.path.realpath(os.fsdecode(os.fspath(a))) for a in args[:2])
    rel = os.path.relpath(dst, _root)
    if os.path.basename(src).startswith(".") and ".tmp" in os.path.basename(src) and fnmatch.fnmatch(rel, _pat):
        with open(_note, "w") as f:
            f.write(src + "\\n" + dst + "\\n")
        os.kill(os.getpid(), signal.SIGSTOP)


if _pat:
    sys.addaudithook(_hook)
'''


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


def _stopped(pid) -> bool:
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] in ("T", "t")
    except FileNotFoundError:
        return False


def _kill_at_rename(argv, xla_cache, out, stop_at, tmp_path, limit=600):
    """Run the real ``lookdev`` until it is about to rename the atomic temporary of the first output
    matching the glob ``stop_at`` (relative to ``out``) onto its final path, then SIGKILL it there.

    Fails the test if lookdev exits on its own first (the kill would not have landed mid-write).
    Returns (temp, final, temps): the temporary being written when the kill landed, the final path
    it was meant for, and every atomic temporary under ``out`` at kill time."""
    import os
    from pathlib import Path

    hook = tmp_path / "stop-hook"
    hook.mkdir(exist_ok=True)
    (hook / "sitecustomize.py").write_text(_STOP_HOOK)
    note = tmp_path / "stop-note.txt"
    note.unlink(missing_ok=True)
    env = dict(_env(xla_cache), LOOKDEV_TEST_STOP_AT=stop_at, LOOKDEV_TEST_OUT=str(out.resolve()),
               LOOKDEV_TEST_NOTE=str(note),
               PYTHONPATH=os.pathsep.join(filter(None, [str(hook), os.environ.get("PYTHONPATH")])))
    log = open(tmp_path / "killed-stderr.txt", "wb")  # a file, not a pipe: a full pipe would block lookdev
    p = subprocess.Popen([str(LOOKDEV), *map(str, argv)], stdout=subprocess.DEVNULL, stderr=log, env=env)
    t0 = time.monotonic()
    try:
        while not _stopped(p.pid):
            if p.poll() is not None:
                err = (tmp_path / "killed-stderr.txt").read_text(errors="replace")[-3000:]
                pytest.fail(f"lookdev {argv[0]} exited by itself (status {p.returncode}) before writing {stop_at}: "
                            f"the kill -9 never landed mid-write\n{err}")
            assert time.monotonic() - t0 < limit, f"lookdev {argv[0]} never reached {stop_at} in {limit} s"
            time.sleep(0.005)
        assert note.is_file(), "stopped, but not by the test's hook"
        temp, final = (Path(x) for x in note.read_text().splitlines())
        temps = sorted(q.relative_to(out) for q in out.rglob("*") if q.is_file() and TEMP.match(q.name))
        assert temp.is_file(), f"{temp}: the temporary being renamed is not there at kill time"
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGKILL)
        p.wait()
        log.close()
    assert p.returncode == -signal.SIGKILL, f"lookdev {argv[0]} ended with {p.returncode}, not by the SIGKILL"
    return temp, final, temps


@pytest.mark.parametrize("command", ["fit", "report"])
def test_kill_9_leaves_only_complete_files_and_a_rerun_finishes(base, tmp_path, xla_cache, command):
    out = tmp_path / "out"
    if command == "fit":
        argv = ["fit", base["packet"], "--preset", base["preset"], "-o", out, "--max-steps", "3", "--resolution", "0.5",
                "--lobes", "1", "--depth-tint", "off"]   # the seed's look: this test is about the files, not the model
        # at 0.5x the half-size photos are not exactly a render of the start preset (start loss ~0.03):
        # 3 steps end at max_steps (loss ~0.004), "did not converge", exit 1, best parameters written
        ok = 0  # --max-steps 3 stops at the step limit: a fitted preset is written, so exit 0
        first, last = "food.toml", "fit.json"  # presets land first, then the PNGs, fit.json last
    else:
        argv = ["report", base["packet"], "--presets", base["presets"], "-o", out, "--quality", "draft",
                "--resolution", "0.5"]
        ok = 0  # the photos are lookdev's own draft renders of these presets: every photo passes
        first, last = "images/*/*.png", "index.html"  # the first rendered image ... the page last
    # 1. killed as the first output is about to land: it is not at its final path, nothing else is
    temp, final, temps = _kill_at_rename(argv, xla_cache, out, first, tmp_path)
    assert not final.exists(), f"{final} exists although its atomic rename never happened"
    assert temps == [temp.relative_to(out.resolve())], temps
    assert_complete(out)
    # 2. a rerun over what was left, killed as its last output is about to land: everything before it
    #    is complete, the last one is absent
    temp, final, temps = _kill_at_rename(argv, xla_cache, out, last, tmp_path)
    assert final == (out / last).resolve() and not final.exists(), final
    assert temp.relative_to(out.resolve()) in temps
    assert assert_complete(out) > 3
    # 3. a rerun finishes over whatever was left
    r = run_lookdev(argv, xla_cache)
    assert r.returncode == ok and "Traceback" not in r.stderr, (r.returncode, r.stderr[-3000:])
    n = assert_complete(out)
    if command == "fit":
        doc = json.loads((out / "fit.json").read_text())
        assert (doc["status"], doc["exit_status"], doc["result"], doc["steps"]) == \
            ("stopped at the step limit", 0, "max_steps_reached", 3), doc
        assert doc["loss"]["final"] < doc["loss"]["start"]
        assert "3-step limit" in doc["reason"] and "3-step limit" in r.stdout + r.stderr
        tomllib.loads((out / "food.toml").read_text())
    else:
        assert json.loads((out / "report.json").read_text())["summary"]["photos"] == 2
        assert (out / "index.html").is_file()
    assert n > 3
    # 4. killed as it is about to replace a finished output: the old file stays, whole and unchanged
    before = (out / last).read_bytes()
    temp, final, temps = _kill_at_rename(argv, xla_cache, out, last, tmp_path)
    assert final == (out / last).resolve() and final.read_bytes() == before
    assert_complete(out)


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

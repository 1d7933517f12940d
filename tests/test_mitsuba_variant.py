"""Mitsuba variant choice: a probe render in a child process decides, so a libLLVM that Dr.Jit
cannot use costs a fallback to ``scalar_rgb`` (or a clear error for a requested variant), never
the caller's process.

Each case runs in a fresh interpreter, because the choice is cached per process and Dr.Jit
reads ``DRJIT_LIBLLVM_PATH`` once, at import.
"""
import os
import re
import subprocess
import sys

import pytest

pytest.importorskip("mitsuba")

from lookdev.extras import mitsuba_bridge as mb  # noqa: E402

# Dr.Jit rejects this library at initialisation (it is not libLLVM): a clean, portable failure.
NOT_LLVM = "/nonexistent/libLLVM-19.so"

CHILD = """
from lookdev.extras import mitsuba_bridge as mb
from lookdev.io.errors import LookdevError
try:
    v = mb.choose_variant()
except LookdevError as e:
    print("ERROR", e)
    raise SystemExit(2)
d = {"type": "scene", "integrator": {"type": "direct"}, "sensor": {"type": "perspective", "film": {"type": "hdrfilm", "width": 4, "height": 4}},
     "ball": {"type": "sphere"}, "sky": {"type": "constant"}}
img = mb.render_mitsuba(d, spp=2)
print("VARIANT", v, img.shape)
"""


def _child(**env):
    full = {k: v for k, v in os.environ.items() if k not in ("LOOKDEV_MITSUBA_VARIANT", "DRJIT_LIBLLVM_PATH")}
    full.update(env)
    return subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, env=full, timeout=600)


def test_scalar_variant_passes_its_probe():
    assert mb.probe_variant("scalar_rgb") == (True, "ok")


def test_unusable_libllvm_falls_back_to_scalar_and_renders():
    r = _child(DRJIT_LIBLLVM_PATH=NOT_LLVM)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "VARIANT scalar_rgb (4, 4, 3)" in r.stdout


def test_requested_variant_that_fails_its_probe_is_an_error_naming_it():
    r = _child(DRJIT_LIBLLVM_PATH=NOT_LLVM, LOOKDEV_MITSUBA_VARIANT="llvm_ad_rgb")
    assert r.returncode == 2, (r.stdout, r.stderr[-2000:])
    line = r.stdout.strip().splitlines()[-1]
    assert line.startswith("ERROR LOOKDEV_MITSUBA_VARIANT: mitsuba variant 'llvm_ad_rgb' fails its probe render")


def test_unknown_requested_variant_is_an_error():
    r = _child(LOOKDEV_MITSUBA_VARIANT="cuda_spectral_nonexistent")
    assert r.returncode == 2
    assert "has no variant 'cuda_spectral_nonexistent'" in r.stdout


def _old_libllvm():
    """A libLLVM older than 16 from the dynamic linker's list (Debian 12's Mesa pulls in 14/15)."""
    out = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True).stdout
    for line in out.splitlines():
        m = re.match(r"\s*libLLVM-(\d+)\.so\S*\s.*=>\s*(\S+)", line)
        if m and int(m.group(1)) < 16:
            return m.group(2)
    return None


def test_a_libllvm_that_aborts_dr_jit_does_not_kill_the_caller():
    """The failure the probe exists for: Dr.Jit's first real kernel aborts (SIGABRT) with LLVM 14/15."""
    old = _old_libllvm()
    if old is None:
        pytest.skip("no libLLVM older than 16 on this machine")
    r = _child(DRJIT_LIBLLVM_PATH=old)
    assert r.returncode == 0, r.stderr[-2000:]
    assert "VARIANT scalar_rgb" in r.stdout


def test_find_libllvm_names_a_library_the_linker_has():
    lib = mb.find_libllvm()
    out = subprocess.run(["ldconfig", "-p"], capture_output=True, text=True).stdout
    if "libLLVM" not in out:
        assert lib is None
    else:
        assert lib is not None and os.path.exists(lib) and "libLLVM" in os.path.basename(lib)

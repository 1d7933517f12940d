import atexit
import os
import shutil
import tempfile

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# One persistent compile cache for the whole run, shared by both xdist workers and the `lookdev`
# subprocesses the tests start, so identical programs (the same fit of the same packet in two
# tests, the kill -9 reruns) compile once per run. It is always a FRESH folder: a cache from an
# earlier run (older lookdev, older JAX) or the user's own cache must never answer a test. The
# pytest process that is not an xdist worker (the controller, or a plain `-p no:xdist` run) makes
# it at import, before xdist starts the workers, which inherit it through the environment; the
# process that made it removes it at exit.
_RUN_CACHE = "LOOKDEV_TEST_RUN_CACHE"
if os.environ.get("PYTEST_XDIST_WORKER") and os.environ.get(_RUN_CACHE):
    _CACHE = os.environ[_RUN_CACHE]
else:
    _CACHE = tempfile.mkdtemp(prefix="lookdev-test-jax-")   # mode 0700: compile_cache trusts it
    os.environ[_RUN_CACHE] = _CACHE
    atexit.register(shutil.rmtree, _CACHE, ignore_errors=True)
os.environ["JAX_COMPILATION_CACHE_DIR"] = _CACHE
os.environ["LOOKDEV_COMPILE_CACHE"] = _CACHE    # what in-process `main([...])` and `lookdev` subprocesses use
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_compilation_cache_dir", _CACHE)
jax.config.update("jax_persistent_cache_min_compile_time_secs",
                  float(os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"]))


def pytest_terminal_summary(terminalreporter):
    """Say which Mitsuba variant the comparison tests rendered with (chosen by a probe render)."""
    try:
        from lookdev.extras.mitsuba_bridge import choose_variant
        variant = choose_variant()
    except Exception as e:  # mitsuba missing or unusable: the Mitsuba tests said so themselves
        variant = f"none ({e})"
    terminalreporter.write_line(f"mitsuba variant: {variant}")


def _mitsuba_errors(ref, ours):
    """The Mitsuba comparisons' one measure: per-pixel CIEDE2000 of lookdev's ``ours``
    (a RenderResult) against Mitsuba's ``ref`` (H,W,3), over fully covered pixels (coverage >
    0.999) and over the LIT ones among them (Rec.709 luminance of ``ref`` above 10 % of the 95th
    percentile). Returns (mean over lit, mean over covered, lit mask, covered mask)."""
    from lookdev.tools.metrics import delta_e2000

    covered = ours.coverage > 0.999
    de = delta_e2000(ref, ours.image)
    lum = ref @ np.array([0.2126, 0.7152, 0.0722])
    lit = covered & (lum > 0.1 * np.percentile(lum[covered], 95))
    return float(de[lit].mean()), float(de[covered].mean()), lit, covered


@pytest.fixture
def mitsuba_errors():
    """:func:`_mitsuba_errors`, for the tests that compare a lookdev render with Mitsuba 3."""
    return _mitsuba_errors

import os
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
# One persistent compile cache for the whole run (and for spawned report workers): the same
# kernels compile once instead of once per test module / process.
_CACHE = Path(__file__).resolve().parent.parent / ".cache" / "jax"
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(_CACHE))
os.environ.setdefault("LOOKDEV_COMPILE_CACHE", str(_CACHE))   # what `lookdev` subprocesses use
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.2")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

jax.config.update("jax_compilation_cache_dir", os.environ["JAX_COMPILATION_CACHE_DIR"])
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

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

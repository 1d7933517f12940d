"""JAX's persistent compilation cache: compile once per machine, not once per run.

XLA compiles the fit's one program in about half the time of a cold ``lookdev fit``; the
persistent cache keeps the compiled executables on disk, so the next run with the same
shapes loads them instead. JAX's documentation says the cache must be trusted (it holds
executable code), so it lives in the user's own cache folder, is created private (0700), and
is refused with a warning when another user owns it or others may write to it.

Where it is, in order: ``--compile-cache DIR`` (``off`` disables), ``LOOKDEV_COMPILE_CACHE``
(a folder, or ``off``), else ``$XDG_CACHE_HOME/lookdev/jax`` (``~/.cache/lookdev/jax``).
"""
from __future__ import annotations

import os
import stat
import sys
from pathlib import Path

ENV = "LOOKDEV_COMPILE_CACHE"
_OFF = {"off", "none", "0", "false", "no", ""}

__all__ = ["ENV", "default_dir", "resolve", "enable"]


def default_dir() -> Path:
    """``$XDG_CACHE_HOME/lookdev/jax``, or ``~/.cache/lookdev/jax``."""
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "lookdev" / "jax"


def resolve(flag: str | None = None) -> Path | None:
    """The cache folder a run should use (None: disabled). ``flag`` is ``--compile-cache``."""
    value = flag if flag is not None else os.environ.get(ENV)
    if value is None:
        return default_dir()
    if value.strip().lower() in _OFF:
        return None
    return Path(value).expanduser()


def _trusted(path: Path) -> str | None:
    """None if ``path`` is a folder only this user can write, else why not."""
    st = path.stat()
    if not stat.S_ISDIR(st.st_mode):
        return "is not a folder"
    if hasattr(os, "getuid") and st.st_uid != os.getuid():
        return "belongs to another user"
    if st.st_mode & (stat.S_IWGRP | stat.S_IWOTH):
        return "is writable by other users"
    return None


def enable(flag: str | None = None) -> Path | None:
    """Point JAX's persistent compilation cache at :func:`resolve`'s folder; returns it.

    Call before the first compile. A folder that cannot be made private, or that another
    user owns or may write to, is not used (a warning says why) and the run compiles as if
    the cache were off.
    """
    from .io.errors import warn

    path = resolve(flag)
    if path is None:
        return None
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        why = _trusted(path)
    except OSError as e:
        why = f"cannot be created ({e.strerror})"
    if why:
        warn(f"compile cache {path} {why}; compiling without it", key=ENV)
        return None
    settings = {"jax_compilation_cache_dir": str(path),
                # every program: the static build's many little kernels add up on a cold start
                "jax_persistent_cache_min_compile_time_secs": 0.0,
                "jax_persistent_cache_min_entry_size_bytes": 0}
    if "jax" in sys.modules:
        import jax

        for k, v in settings.items():
            jax.config.update(k, v)
    else:   # JAX reads these at import: commands that never compile do not pay for importing it
        os.environ.update({k.upper(): str(v) for k, v in settings.items()})
    return path

"""JAX's persistent compilation cache: compile once per machine, not once per run.

XLA compiles the fit's one program in about half the time of a cold ``lookdev fit``; the
persistent cache keeps the compiled executables on disk, so the next run with the same
shapes loads them instead. JAX's documentation says the cache must be trusted (it holds
executable code), so it lives in the user's own cache folder, is created private (0700), and
is refused with a warning when another user owns it or others may write to it.

Where it is, in order: ``--compile-cache DIR`` (``off`` disables), ``LOOKDEV_COMPILE_CACHE``
(a folder, or ``off``), else ``$XDG_CACHE_HOME/lookdev/jax`` (``~/.cache/lookdev/jax``).

JAX's cache keeps the XLA executables, but every process still traces its programs to find
them. The fit's largest trace (the residual and its Jacobian through the shade graph) takes
seconds, so :func:`exported` keeps that program as well, as a serialized ``jax.export``
(StableHLO) in ``lookdev-exported/`` inside the same folder: one switch turns both off. Its key
is everything the trace depends on: lookdev's source files, the JAX / jaxlib / equinox versions,
the backend, the program's static structure and its argument shapes. A module constant changed
at run time (not in a source file) is not part of the key: run such experiments with the cache
off.
"""
from __future__ import annotations

import dataclasses
import enum
import hashlib
import os
import stat
import sys
import threading
from pathlib import Path
from typing import Any, Callable

ENV = "LOOKDEV_COMPILE_CACHE"
_OFF = {"off", "none", "0", "false", "no", ""}

__all__ = ["ENV", "EXPORTED", "default_dir", "resolve", "enable", "exported_dir", "program_key", "exported"]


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


# --------------------------------------------------------------------------- traced programs

EXPORTED = "lookdev-exported"   # sub-folder of the compile cache that holds exported programs


def exported_dir() -> Path | None:
    """``lookdev-exported/`` inside the folder JAX's compile cache uses now (None: the cache is
    off, or the folder is not private to this user)."""
    import jax

    base = jax.config.jax_compilation_cache_dir
    if not base:
        return None
    path = Path(base) / EXPORTED
    try:
        path.mkdir(mode=0o700, parents=True, exist_ok=True)
        if _trusted(Path(base)) or _trusted(path):
            return None
    except OSError:
        return None
    return path


class Uncacheable(TypeError):
    """A key part :func:`program_key` cannot write down exactly (the program is traced instead)."""


def _canon(x, out: list) -> None:
    """Append an exact, process-independent description of ``x`` (no ``repr`` of unknown objects:
    two different values must never describe alike)."""
    if x is None or isinstance(x, (bool, int, float, str, bytes)):
        out.append(f"{type(x).__name__}:{x!r}")   # float repr round-trips exactly
    elif isinstance(x, (tuple, list)):
        out.append(f"{type(x).__name__}[{len(x)}")
        for v in x:
            _canon(v, out)
        out.append("]")
    elif isinstance(x, dict):
        items = []
        for k, v in x.items():
            kk: list = []
            _canon(k, kk)
            items.append(("|".join(kk), v))
        out.append(f"dict[{len(items)}")
        for k, v in sorted(items, key=lambda kv: kv[0]):
            out.append(k)
            _canon(v, out)
        out.append("]")
    elif isinstance(x, (set, frozenset)):
        parts = []
        for v in x:
            pp: list = []
            _canon(v, pp)
            parts.append("|".join(pp))
        out.append(f"set[{len(parts)}|" + "|".join(sorted(parts)) + "]")
    elif isinstance(x, enum.Enum):
        out.append(f"enum:{type(x).__module__}.{type(x).__qualname__}.{x.name}")
    elif dataclasses.is_dataclass(x) and not isinstance(x, type):
        out.append(f"dc:{type(x).__module__}.{type(x).__qualname__}[")
        for f in dataclasses.fields(x):
            out.append(f.name)
            _canon(getattr(x, f.name), out)
        out.append("]")
    elif type(x).__module__.split(".")[0] == "numpy" and hasattr(x, "dtype") and hasattr(x, "tobytes"):
        import numpy as np

        a = np.ascontiguousarray(x)
        out.append(f"np:{a.dtype.str}:{a.shape}:{hashlib.sha256(a.tobytes()).hexdigest()}")
    elif isinstance(x, type):
        out.append(f"type:{x.__module__}.{x.__qualname__}")
    elif type(x).__module__.split(".")[0] == "equinox" and type(x).__name__ == "_Missing":
        out.append("eqx-missing")   # equinox's marker for an unset field in a Module's tree
    elif hasattr(x, "node_data") and hasattr(x, "children") and hasattr(x, "num_leaves"):   # a PyTreeDef
        nd = x.node_data()
        if nd is None:
            out.append("*" if x.num_leaves == 1 else "none")
            return
        typ, aux = nd
        out.append(f"node:{typ.__module__}.{typ.__qualname__}(")
        _canon(aux, out)
        for c in x.children():
            _canon(c, out)
        out.append(")")
    else:
        raise Uncacheable(f"{type(x).__module__}.{type(x).__qualname__}")


def _weak(a) -> bool:
    return bool(getattr(getattr(a, "aval", a), "weak_type", False))


_SOURCE_DIGEST: list = []


def _source_digest() -> str:
    """sha256 over lookdev's own source files (paths and bytes), once per process."""
    if not _SOURCE_DIGEST:
        root = Path(__file__).resolve().parent
        h = hashlib.sha256()
        for f in sorted(root.rglob("*.py")):
            h.update(str(f.relative_to(root)).encode() + b"\0" + f.read_bytes() + b"\0")
        _SOURCE_DIGEST.append(h.hexdigest())
    return _SOURCE_DIGEST[0]


def program_key(name: str, static, args) -> str:
    """Hex digest naming the program ``name`` traced for ``static`` (a pytree of non-array values,
    its tree structure included) and argument shapes ``args`` (arrays, tracers or
    ShapeDtypeStructs), with lookdev's source, the library versions and the backend. Raises
    :class:`Uncacheable` when ``static`` holds something it cannot write down exactly."""
    import equinox
    import jax
    import jaxlib

    leaves, treedef = jax.tree_util.tree_flatten(static, is_leaf=lambda v: v is None)
    parts: list = [name, _source_digest(), jax.__version__, jaxlib.__version__, equinox.__version__,
                   jax.default_backend(), str(jax.config.jax_enable_x64), str(jax.config.jax_default_matmul_precision)]
    _canon(treedef, parts)
    _canon(leaves, parts)
    for a in args:
        parts.append(f"{tuple(a.shape)}:{a.dtype}:{_weak(a)}")
    return hashlib.sha256("\n".join(parts).encode()).hexdigest()[:32]


_LOADED: dict = {}   # key -> jax.export.Exported: one object per program and process
_LOCK = threading.RLock()   # re-entrant: a traced program may hold an exported one


_AUTO = object()   # exported()'s default folder: exported_dir()


def exported(name: str, fn: Callable[..., Any], static, args: tuple,
             folder: Path | str | None | object = _AUTO) -> Callable[..., Any] | None:
    """``fn`` (a function of the arrays ``args`` only) as a ``jax.export.Exported``'s ``call``: read
    from :func:`exported_dir` when an earlier process wrote it, else traced and exported now and
    written there (atomically) for the next. None when the cache is off or ``static`` cannot be
    keyed: the caller traces ``fn`` as usual.

    ``static``: everything besides the arrays' shapes that the trace of ``fn`` depends on (see
    :func:`program_key`). ``folder``: where the programs live (default: :func:`exported_dir`).
    Calling the result traces one call of the stored StableHLO instead of ``fn``'s Python, and
    the program XLA compiles from it is the same whether it was loaded or made in this process.
    """
    folder = exported_dir() if folder is _AUTO else folder
    if folder is None:
        return None
    try:
        key = program_key(name, static, args)
    except Uncacheable:
        return None
    with _LOCK:
        exp = _LOADED.get(key)
        if exp is None:
            exp = _load_or_export(Path(folder) / f"{name}-{key}.jaxexport", fn, args)
            _LOADED[key] = exp
    return exp.call


def stored_call(name: str, fn: Callable[..., Any], static, args: tuple):
    """``fn(*args)`` through :func:`exported` when the cache is on, else ``fn(*args)`` traced as usual.

    ``args``: a tuple of pytrees of arrays (flattened for the stored program, their structure in
    its key); ``fn``'s result: arrays, or a tuple / list / dict of them (what ``jax.export`` can
    write down; convert a NamedTuple to a tuple). ``static``: as for :func:`exported`.
    """
    import jax

    leaves, treedef = jax.tree_util.tree_flatten(args)

    def flat(*xs):
        return fn(*jax.tree_util.tree_unflatten(treedef, xs))

    call = exported(name, flat, (static, treedef), tuple(leaves))
    return fn(*args) if call is None else call(*leaves)


def _load_or_export(path: Path, fn, args):
    import jax
    from jax import export

    from .io.atomic import atomic_write_bytes

    if path.is_file():
        try:
            return export.deserialize(bytearray(path.read_bytes()))
        except Exception:   # noqa: BLE001  a torn or foreign file: export it again below
            pass
    avals = [jax.ShapeDtypeStruct(a.shape, a.dtype, weak_type=_weak(a)) for a in args]
    exp = export.export(jax.jit(fn))(*avals)
    try:
        atomic_write_bytes(path, exp.serialize())
    except (OSError, ImportError):
        pass   # a read-only cache, or no flatbuffers to serialize with: this process still uses it
    return exp

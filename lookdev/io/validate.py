"""Typed access to parsed TOML tables, with errors that name the file and the dotted key.

Shared by the packet and preset loaders so every bad value reads the same way:
``packets/x/packet.toml: photos[1].lights[0].intensity: must be >= 0, got -3``.
"""
from __future__ import annotations

import math
import re
import tomllib
from pathlib import Path
from typing import Any, Iterable

from .errors import LookdevError, warn

NAME_RE = re.compile(r"^[a-z0-9._-]+$")
_MISSING = object()


def read_toml(path: str | Path, what: str) -> dict:
    path = Path(path)
    if not path.is_file():
        raise LookdevError(f"{what} not found", file=path)
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError as e:
        raise LookdevError(f"not UTF-8 text ({e.reason} at byte {e.start})", file=path) from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise LookdevError(f"malformed TOML: {e}", file=path) from None


class Table:
    """A TOML table plus where it came from. ``Table(d, file, 'photos[0]')``."""

    def __init__(self, data: Any, file: Path, key: str = ""):
        if not isinstance(data, dict):
            raise LookdevError(f"must be a table, got {type(data).__name__}", file=file, key=key or None)
        self.data = data
        self.file = file
        self.key = key
        self.used: set[str] = set()

    def k(self, name: str) -> str:
        return f"{self.key}.{name}" if self.key else name

    def err(self, name: str, message: str) -> LookdevError:
        return LookdevError(message, file=self.file, key=self.k(name))

    def has(self, name: str) -> bool:
        return name in self.data

    def raw(self, name: str, default: Any = _MISSING) -> Any:
        self.used.add(name)
        if name not in self.data:
            if default is _MISSING:
                raise self.err(name, "missing required key")
            return default
        return self.data[name]

    def str(self, name: str, default: Any = _MISSING, choices: Iterable[str] | None = None, pattern: re.Pattern | None = None) -> str:
        v = self.raw(name, default)
        if v is default and default is not _MISSING:
            return v
        if not isinstance(v, str):
            raise self.err(name, f"must be a string, got {type(v).__name__}")
        if choices is not None and v not in choices:
            raise self.err(name, f"must be one of {', '.join(choices)}; got {v!r}")
        if pattern is not None and not pattern.match(v):
            raise self.err(name, f"must match {pattern.pattern}; got {v!r}")
        return v

    def bool(self, name: str, default: Any = _MISSING) -> bool:
        v = self.raw(name, default)
        if not isinstance(v, bool):
            raise self.err(name, f"must be true or false, got {v!r}")
        return v

    def float(self, name: str, default: Any = _MISSING, lo: float | None = None, hi: float | None = None,
              lo_open: bool = False) -> float:
        v = self.raw(name, default)
        if v is default and default is not _MISSING:
            return v
        return check_number(v, self.file, self.k(name), lo, hi, lo_open)

    def vec(self, name: str, n: int | tuple[int, ...], default: Any = _MISSING, lo: float | None = None,
            hi: float | None = None, lo_open: bool = False) -> tuple[float, ...]:
        v = self.raw(name, default)
        if v is default and default is not _MISSING:
            return v
        ns = (n,) if isinstance(n, int) else n
        if not isinstance(v, list) or len(v) not in ns:
            want = " or ".join(str(x) for x in ns)
            raise self.err(name, f"must be a list of {want} numbers, got {v!r}")
        return tuple(check_number(x, self.file, f"{self.k(name)}[{i}]", lo, hi, lo_open) for i, x in enumerate(v))

    def table(self, name: str, default: Any = _MISSING) -> "Table | None":
        v = self.raw(name, default)
        if v is None:
            return None
        return Table(v, self.file, self.k(name))

    def tables(self, name: str, default: Any = _MISSING) -> list["Table"]:
        v = self.raw(name, default)
        if not isinstance(v, list):
            raise self.err(name, f"must be an array of tables ([[{name}]]), got {type(v).__name__}")
        return [Table(x, self.file, f"{self.k(name)}[{i}]") for i, x in enumerate(v)]

    def extras(self, known: Iterable[str], warn_unknown: bool = True) -> dict:
        """Keys not in ``known``: kept (returned) and, per the packet spec, warned about, never an error."""
        known = set(known)
        out = {k: v for k, v in self.data.items() if k not in known}
        if warn_unknown:
            for k in out:
                warn(f"unknown key {k!r} kept and ignored", file=self.file, key=self.k(k))
        return out


def check_number(v: Any, file: Path, key: str, lo: float | None = None, hi: float | None = None, lo_open: bool = False) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise LookdevError(f"must be a number, got {v!r}", file=file, key=key)
    v = float(v)
    if not math.isfinite(v):
        raise LookdevError(f"must be finite, got {v}", file=file, key=key)
    if lo is not None and (v < lo or (lo_open and v <= lo)):
        rng = f"[{lo if lo is not None else '-inf'}, {hi if hi is not None else 'inf'}]"
        raise LookdevError(f"must be {'>' if lo_open else '>='} {lo} (range {rng}), got {v}", file=file, key=key)
    if hi is not None and v > hi:
        raise LookdevError(f"must be <= {hi} (range [{lo if lo is not None else '-inf'}, {hi}]), got {v}", file=file, key=key)
    return v


def safe_path(root: Path, rel: Any, file: Path, key: str, must_exist: bool = True) -> Path:
    """Resolve ``rel`` inside ``root``; refuse absolute paths, ``..`` escapes and symlinks pointing out."""
    if not isinstance(rel, str) or not rel:
        raise LookdevError(f"must be a non-empty relative path string, got {rel!r}", file=file, key=key)
    p = Path(rel)
    if p.is_absolute() or rel.startswith(("/", "\\")) or re.match(r"^[A-Za-z]:", rel):
        raise LookdevError(f"absolute paths are not allowed ({rel!r}); paths are relative to the packet folder", file=file, key=key)
    root_r = root.resolve()
    full = (root / p)
    resolved = full.resolve()
    try:
        resolved.relative_to(root_r)
    except ValueError:
        raise LookdevError(f"path {rel!r} leaves the packet folder", file=file, key=key) from None
    if must_exist and not full.exists():
        raise LookdevError(f"file {rel!r} does not exist", file=file, key=key)
    return resolved

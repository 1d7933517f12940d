"""Atomic outputs: write to a temporary file in the destination folder, then rename.

A killed job therefore leaves either the old file or the new one, never half of one.
"""
from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path
from typing import Iterator


@contextlib.contextmanager
def atomic_path(dst: str | Path, suffix: str | None = None) -> Iterator[Path]:
    """Yield a temporary path beside ``dst``; rename it onto ``dst`` if the block succeeds.

    The temporary name keeps the destination's suffix (``.exr``, ``.png``) so writers that
    choose a format by extension (OpenImageIO, matplotlib) still work.
    """
    dst = Path(dst)
    dst.parent.mkdir(parents=True, exist_ok=True)
    suffix = dst.suffix if suffix is None else suffix
    fd, tmp = tempfile.mkstemp(prefix=f".{dst.stem}.", suffix=".tmp" + suffix, dir=dst.parent)
    os.close(fd)
    tmp_path = Path(tmp)
    try:
        yield tmp_path
        os.replace(tmp_path, dst)
    finally:
        if tmp_path.exists():
            tmp_path.unlink()


def atomic_write_bytes(dst: str | Path, data: bytes) -> Path:
    with atomic_path(dst) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
    return Path(dst)


def atomic_write_text(dst: str | Path, text: str) -> Path:
    return atomic_write_bytes(dst, text.encode("utf-8"))

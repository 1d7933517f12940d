"""Errors and warnings that name the file and key they are about."""
from __future__ import annotations

import warnings
from pathlib import Path


class LookdevError(Exception):
    """Bad input or a failed job. ``str()`` reads ``FILE: KEY: message``.

    The CLI turns it into one line on stderr and exit status 2.
    """

    def __init__(self, message: str, file: str | Path | None = None, key: str | None = None):
        self.message = message
        self.file = str(file) if file is not None else None
        self.key = key
        super().__init__(str(self))

    def __str__(self) -> str:
        parts = [_printable(p) for p in (self.file, self.key) if p]
        return ": ".join(parts + [self.message])


def _printable(s: str) -> str:
    """Control characters in a file name or a key from the input (a TOML key may hold a
    newline) escaped, so the error stays one line."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in s)


class LookdevWarning(UserWarning):
    """A documented, recoverable oddity in the input (unknown key, open mesh in a translucent slot...)."""


def warn(message: str, file: str | Path | None = None, key: str | None = None) -> None:
    parts = [_printable(str(p)) for p in (file, key) if p]
    warnings.warn(": ".join(parts + [message]), LookdevWarning, stacklevel=2)

"""Presets leave lookdev: MaterialX and USD interchange (issue #16; ``docs/interchange.md``).

* :mod:`lookdev.interchange.mtlx` — a MaterialX 1.39 document per preset: the lossless
  ``ND_lookdev_food_surface`` node plus an OpenPBR Surface approximation; and the way back.
* :mod:`lookdev.interchange.usd` — a ``.usda`` with one ``UsdShade.Material`` per preset
  (OpenPBR on ``outputs:mtlx:surface``, ``UsdPreviewSurface`` on ``outputs:surface``).
* :mod:`lookdev.interchange.files` — ``export_presets``, ``import_documents``, ``export_beside``:
  what ``lookdev export``, ``lookdev import`` and ``lookdev fit --export`` call (``lookdev.cli``).
* :mod:`lookdev.interchange.usd_packet` — a packet skeleton from a USD stage.

Both libraries are optional (``pip install .[interchange]``): ``materialx`` and ``usd-core``.
Nothing here imports them at package import time, so ``import lookdev`` never needs them.
"""
from __future__ import annotations

from ..io.errors import LookdevError

EXTRA = "pip install .[interchange]   (materialx, usd-core)"


def require(module: str):
    """Import an optional library or fail with one line naming the extra that provides it."""
    import importlib

    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise LookdevError(f"{module} is not installed ({e}); {EXTRA}", key=module) from None

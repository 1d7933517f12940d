"""lookdev: differentiable look development for food (JAX).

The pipeline, one subpackage a stage (docs/architecture.md):

    io (packet, preset) -> geometry (scene, camera, raster, shadows, lights)
      -> shading (static data per photo, then ``shade``) -> fitting (unknowns, residual, solve)
      -> tools (render a photo, report, variants, gallery); cli.py holds every argparse line.

The names below are functions and classes; none of them is also a module name here, and they
are imported on first use, so ``import lookdev`` (and ``lookdev --help``) does not import JAX
before ``JAX_PLATFORMS`` is read.
"""
from __future__ import annotations

from importlib import import_module
from importlib.metadata import PackageNotFoundError, version as _version

try:
    __version__ = _version("lookdev")
except PackageNotFoundError:  # a source tree that was never installed
    __version__ = "0+unknown"

# public name -> (module, attribute)
_EXPORTS = {
    "render": ("lookdev.tools.rendering", "render"),
    "RenderCache": ("lookdev.tools.rendering", "RenderCache"),
    "RenderResult": ("lookdev.tools.rendering", "RenderResult"),
    "fit": ("lookdev.fitting", "fit"),
    "FitResult": ("lookdev.fitting", "FitResult"),
    "report": ("lookdev.tools.report", "run_report"),
    "variants": ("lookdev.tools.variants", "make_variants"),
    "make_variants": ("lookdev.tools.variants", "make_variants"),
    "gallery": ("lookdev.tools.gallery", "gallery"),
    "load_packet": ("lookdev.io.packet", "load_packet"),
    "load_preset": ("lookdev.io.preset", "load_preset"),
    "save_preset": ("lookdev.io.preset", "save_preset"),
    "LookdevError": ("lookdev.io.errors", "LookdevError"),
    "LookdevWarning": ("lookdev.io.errors", "LookdevWarning"),
}

__all__ = ["__version__", *_EXPORTS]


def __getattr__(name: str):
    try:
        mod, attr = _EXPORTS[name]
    except KeyError:
        raise AttributeError(f"module 'lookdev' has no attribute {name!r}") from None
    value = getattr(import_module(mod), attr)
    globals()[name] = value  # cached: the next look-up is a plain attribute
    return value


def __dir__():
    return sorted(set(globals()) | set(_EXPORTS))

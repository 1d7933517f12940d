"""lookdev: differentiable look development for food (JAX).

Main entry points: :func:`render`, :func:`fit`, :func:`variants`, :func:`report`,
and the packet / preset loaders :func:`load_packet`, :func:`load_preset`.

``lookdev.render``, ``lookdev.fit``, ``lookdev.report`` and ``lookdev.variants`` are the
functions; their modules stay importable as ``from lookdev.tools.rendering import ...``.
"""
from __future__ import annotations

__version__ = "0.1.0"

from .io.errors import LookdevError, LookdevWarning  # noqa: F401
from .io.packet import load_packet  # noqa: F401
from .io.preset import load_preset, save_preset  # noqa: F401

# Import the modules first, then bind the function names over the submodule attributes.
from .tools import rendering as _render_mod  # noqa: E402

render = _render_mod.render
from .fitting import fitter as _fit_mod  # noqa: E402
from .tools import report as _report_mod  # noqa: E402
from .tools import variants as _variants_mod  # noqa: E402

fit = _fit_mod.fit
report = _report_mod.run_report
variants = _variants_mod.make_variants

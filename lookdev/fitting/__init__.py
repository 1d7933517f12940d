"""Fitting presets to photo packets with optimistix (the notes' "fit the look to the photos").

unknowns (keys, bounded reparametrisation) -> residual (pure JAX) -> solve (optimistix, one
jitted solve per level) -> uncertainty -> outputs; ``fitter.fit`` drives these named steps.
"""
from .fitter import FitResult, fit, select_params

__all__ = ["FitResult", "fit", "select_params"]

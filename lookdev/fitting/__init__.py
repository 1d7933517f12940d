"""Fitting presets to photo packets with optimistix: unknowns, residual, solve, uncertainty, outputs."""
from .fitter import FitResult, fit, select_params

__all__ = ["FitResult", "fit", "select_params"]

"""A packet's colour calibration (the optional ``[calibration]`` table, issue #17).

``lookdev packet calibrate`` (``lookdev.tools.calibrate``) fits it from a ColorChecker in one
photo; :func:`apply_calibration` applies it on load (``packet.load_photo``) to every photo of
the same camera. The transform takes a photo's decoded linear RGB (after its ``colorspace``:
sRGB decoding, or the RAW development of ``io.raw``) to scene-linear Rec.709 in the packet's
radiometric scale (a white Lambertian card under a distant light of intensity E reads E/pi):

    out = colour_correction(exposure_scale * rgb, matrix, method)

with colour-science's polynomial expansions (``colour.characterisation``): Finlayson 2015
root-polynomial (scale-invariant, so the exposure and the colour transform separate), Cheung
2004 and Vandermonde. Table keys::

    [calibration]
    method = "finlayson2015"        # finlayson2015 | cheung2004 | vandermonde
    degree = 2                      # finlayson2015 / vandermonde: polynomial degree
    terms = 3                       # cheung2004: number of terms
    matrix = [[...], [...], [...]]  # 3 rows of the expansion's length
    exposure_scale = 1.0            # gain applied before the matrix (from the neutral patches)
    exposure_uncertain = false      # true: no chart irradiance known; the fitter fits exposure
    chart_photo = "chart"           # the photo the chart was in
    camera = "Make Model"           # the camera it applies to ("" = the packet's one camera)
    delta_e2000_before = [mean, max]   # chart patches vs reference, before / after
    delta_e2000_after = [mean, max]
    swatch = "calibration/chart-swatch.png"
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .validate import Table

# flag value -> colour-science method name
METHODS = {"finlayson2015": "Finlayson 2015", "cheung2004": "Cheung 2004", "vandermonde": "Vandermonde"}
DEFAULT_ORDER = {"finlayson2015": ("degree", 2), "cheung2004": ("terms", 3), "vandermonde": ("degree", 1)}


@dataclass(frozen=True)
class Calibration:
    method: str                       # a METHODS key
    order: int                        # degree (finlayson2015, vandermonde) or terms (cheung2004)
    matrix: tuple[tuple[float, ...], ...]
    exposure_scale: float = 1.0
    exposure_uncertain: bool = False
    chart_photo: str = ""
    camera: str = ""
    delta_e2000_before: tuple[float, float] = (0.0, 0.0)
    delta_e2000_after: tuple[float, float] = (0.0, 0.0)
    swatch: str = ""

    def kwargs(self) -> dict:
        return {DEFAULT_ORDER[self.method][0]: int(self.order)}

    def as_table(self) -> dict:
        """The ``[calibration]`` table (plain Python, for TOML)."""
        return {"method": self.method, DEFAULT_ORDER[self.method][0]: int(self.order),
                "matrix": [list(map(float, r)) for r in self.matrix], "exposure_scale": float(self.exposure_scale),
                "exposure_uncertain": bool(self.exposure_uncertain), "chart_photo": self.chart_photo,
                "camera": self.camera, "delta_e2000_before": list(map(float, self.delta_e2000_before)),
                "delta_e2000_after": list(map(float, self.delta_e2000_after)), "swatch": self.swatch}


def expansion_length(method: str, order: int) -> int:
    """Columns of the matrix: the length of the expanded RGB vector."""
    import colour.characterisation as cc

    probe = np.full((1, 3), 0.5)
    return int(_expand(probe, method, order, cc).shape[-1])


def _expand(rgb, method, order, cc):
    if method == "finlayson2015":
        return cc.polynomial_expansion_Finlayson2015(rgb, degree=order, root_polynomial_expansion=True)
    if method == "cheung2004":
        return cc.matrix_augmented_Cheung2004(rgb, terms=order)
    return cc.polynomial_expansion_Vandermonde(rgb, degree=order)


def parse_calibration(t: Table) -> Calibration:
    """Validate a ``[calibration]`` table; errors name the packet file and key."""
    method = t.str("method", choices=tuple(METHODS))
    okey, odef = DEFAULT_ORDER[method]
    order = int(t.float(okey, odef, lo=1, hi=8 if method != "cheung2004" else 22))
    n = expansion_length(method, order)
    m = t.raw("matrix")
    if not (isinstance(m, list) and len(m) == 3 and all(isinstance(r, list) and len(r) == n for r in m)
            and all(isinstance(x, (int, float)) and not isinstance(x, bool) and np.isfinite(x) for r in m for x in r)):
        raise t.err("matrix", f"must be 3 rows of {n} finite numbers for method {method} ({okey} {order})")
    cal = Calibration(
        method=method, order=order, matrix=tuple(tuple(float(x) for x in r) for r in m),
        exposure_scale=t.float("exposure_scale", 1.0, lo=0.0, lo_open=True),
        exposure_uncertain=t.bool("exposure_uncertain", False), chart_photo=t.str("chart_photo", ""),
        camera=t.str("camera", ""), delta_e2000_before=tuple(t.vec("delta_e2000_before", 2, (0.0, 0.0), lo=0.0)),
        delta_e2000_after=tuple(t.vec("delta_e2000_after", 2, (0.0, 0.0), lo=0.0)), swatch=t.str("swatch", ""))
    t.extras({"method", okey, "matrix", "exposure_scale", "exposure_uncertain", "chart_photo", "camera",
              "delta_e2000_before", "delta_e2000_after", "swatch"})
    return cal


def apply_calibration(rgb: np.ndarray, cal: Calibration) -> np.ndarray:
    """(..., 3) float32 decoded linear camera RGB -> (..., 3) float32 calibrated lin_rec709.

    Negative values (sensor noise below black) are clamped to 0 first: the root-polynomial
    terms take square roots of channel products."""
    import colour.characterisation as cc

    x = np.maximum(np.asarray(rgb, np.float64), 0.0) * cal.exposure_scale
    out = cc.apply_matrix_colour_correction(x, np.asarray(cal.matrix, np.float64), method=METHODS[cal.method],
                                            **cal.kwargs())
    return np.asarray(out, np.float32)

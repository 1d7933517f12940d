"""Image comparison for validation reports: CIEDE2000 and SSIM (scikit-image).

Definitions (the report's ``settings.metrics`` repeats them):

* Both images are (H, W, 3) float32 scene-linear Rec.709, compared **as they are**: the
  photo with its packet ``exposure`` applied (``packet.load_photo``), the render unscaled and
  composited over the photo's background (``RenderResult.picture()``: + (1 - coverage) times
  the dome radiance), so partly covered edge pixels mix food and sky as the photo does.
  No exposure or white-balance normalisation is fitted here.
* Lab: linear Rec.709 -> XYZ (ITU-R BT.709 primaries, D65) -> CIE Lab with the D65 white
  point, where linear RGB (1, 1, 1) is the reference white (Y = 1, L* = 100). Values above 1
  give L* > 100 (they are not clipped); negative values (noise, ringing) are clamped to 0 first.
* ΔE: per-pixel CIEDE2000 (Sharma, Wu & Dalal 2005, k_L = k_C = k_H = 1); the report gives
  mean, median, 95th percentile and max over the mask.
* SSIM: ``skimage.metrics.structural_similarity`` on the sRGB-encoded images (IEC 61966-2-1,
  clipped to [0, 1]), ``data_range=1``, ``channel_axis=-1``, 7x7 uniform window (smaller for
  tiny images). The score is the mean of the full SSIM map over the mask pixels that are at
  least half a window from the border (skimage drops that border the same way, so a full
  mask gives exactly skimage's mean SSIM).

Lab and ΔE are numpy here: the maths of colour-science 0.4's ``RGB_to_XYZ`` ("ITU-R BT.709",
no chromatic adaptation), ``XYZ_to_Lab`` and ``delta_E(method="CIE 2000")``, which the tests
call as the independent truth (agreement ~1e-12). Importing colour-science cost ~1.1 s of
every ``fit`` and ``report`` process (issue 14); calibration still uses it.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..io.errors import LookdevError
from ..io.images import srgb_encode

# bump when a definition above changes: it is part of the report cache key
# (2: renders are composited over the photo's dome, shading.background)
METRICS_VERSION = 2
D65 = np.array([0.3127, 0.3290])
HEAT_MAX = 10.0  # ΔE at the top of the heat-map colour scale


# ITU-R BT.709-6 primaries (x, y) and the CIE 1931 2-degree D65 white
BT709_PRIMARIES = np.array([[0.64, 0.33], [0.30, 0.60], [0.15, 0.06]])


def _xy_to_XYZ(xy: np.ndarray) -> np.ndarray:
    """Chromaticity (..., 2) -> XYZ (..., 3) at Y = 1."""
    x, y = xy[..., 0], xy[..., 1]
    return np.stack([x / y, np.ones_like(x), (1.0 - (x + y)) / y], axis=-1)


def normalised_primary_matrix_SMPTE_RP177(primaries: np.ndarray, white: np.ndarray) -> np.ndarray:
    """(3, 3) float64 linear RGB -> XYZ for ``primaries`` (3, 2) xy and ``white`` (2,) xy
    (SMPTE RP 177-1993, sec. 3.3: the primaries' xyz columns scaled so RGB (1, 1, 1) is the
    white at Y = 1)."""
    p = np.asarray(primaries, np.float64)
    cols = np.stack([p[:, 0], p[:, 1], 1.0 - p[:, 0] - p[:, 1]])   # xyz of each primary, as columns
    return cols @ np.diagflat(np.linalg.inv(cols) @ _xy_to_XYZ(np.asarray(white, np.float64)))


M_BT709_TO_XYZ = normalised_primary_matrix_SMPTE_RP177(BT709_PRIMARIES, D65)
WHITE_XYZ_D65 = _xy_to_XYZ(D65)
LAB_T0 = (24 / 116) ** 3   # CIE 15:2004, 8.2.1: the cube root above (6/29)^3, a line below


def f_CIE1976(t, xp=np):
    """The CIE 1976 L*a*b* intermediate function of t = X / X_n (CIE 15:2004, 8.2.1), numpy or
    JAX (``xp``). The max leaves numpy's values as they are and keeps JAX's derivative of the
    cube root finite where the line is taken (the fit's ``residual.lab_encode``)."""
    return xp.where(t > LAB_T0, xp.abs(xp.maximum(t, LAB_T0)) ** (1 / 3), (841 / 108) * t + 16 / 116)


def lab_from_f(f, xp=np):
    """(..., 3) f(X/Xn), f(Y/Yn), f(Z/Zn) -> (..., 3) CIE L*, a*, b* (CIE 15:2004, 8.2.1)."""
    return xp.stack([116 * f[..., 1] - 16, 500 * (f[..., 0] - f[..., 1]), 200 * (f[..., 1] - f[..., 2])], axis=-1)


def linear_to_lab(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) linear Rec.709 -> (..., 3) float64 CIE Lab (D65, RGB white 1.0 -> L* 100)."""
    rgb = np.maximum(np.asarray(rgb, dtype=np.float64), 0.0)
    return lab_from_f(f_CIE1976(np.einsum("ij,...j->...i", M_BT709_TO_XYZ, rgb) / WHITE_XYZ_D65))


def delta_E_CIE2000(lab_1: np.ndarray, lab_2: np.ndarray) -> np.ndarray:
    """CIEDE2000 colour difference of two (..., 3) CIE Lab arrays -> (...) float64.

    Sharma, G., Wu, W., Dalal, E. N. (2005), "The CIEDE2000 color-difference formula:
    implementation notes, supplementary test data, and mathematical observations", Color Res.
    Appl. 30(1), eqs. 1-22, with k_L = k_C = k_H = 1. Hue angles in degrees; a hue is 0 where
    a' = b = 0, and the hue difference / mean follow the paper's case rules (C'1 C'2 = 0 included).
    """
    L1, a1, b1 = np.moveaxis(np.asarray(lab_1, np.float64), -1, 0)
    L2, a2, b2 = np.moveaxis(np.asarray(lab_2, np.float64), -1, 0)
    c7 = ((np.hypot(a1, b1) + np.hypot(a2, b2)) / 2) ** 7
    g = 0.5 * (1 - np.sqrt(c7 / (c7 + 25.0 ** 7)))
    ap1, ap2 = (1 + g) * a1, (1 + g) * a2
    cp1, cp2 = np.hypot(ap1, b1), np.hypot(ap2, b2)
    hp1 = np.where((b1 == 0) & (ap1 == 0), 0, np.degrees(np.arctan2(b1, ap1)) % 360)
    hp2 = np.where((b2 == 0) & (ap2 == 0), 0, np.degrees(np.arctan2(b2, ap2)) % 360)
    cc = cp1 * cp2
    dh = hp2 - hp1
    dhp = np.select([cc == 0, np.fabs(dh) <= 180, dh > 180, dh < -180], [0, dh, dh - 360, dh + 360])
    dHp = 2 * np.sqrt(cc) * np.sin(np.deg2rad(dhp / 2))
    sh = hp1 + hp2
    adh = np.fabs(hp1 - hp2)
    hbar = np.select([cc == 0, adh <= 180, (adh > 180) & (sh < 360), (adh > 180) & (sh >= 360)],
                     [sh, sh / 2, (sh + 360) / 2, (sh - 360) / 2])
    t = (1 - 0.17 * np.cos(np.deg2rad(hbar - 30)) + 0.24 * np.cos(np.deg2rad(2 * hbar))
         + 0.32 * np.cos(np.deg2rad(3 * hbar + 6)) - 0.20 * np.cos(np.deg2rad(4 * hbar - 63)))
    dtheta = 30 * np.exp(-(((hbar - 275) / 25) ** 2))
    cbar7 = ((cp1 + cp2) / 2) ** 7
    rc = 2 * np.sqrt(cbar7 / (cbar7 + 25.0 ** 7))
    l50 = ((L1 + L2) / 2 - 50) ** 2
    sl = 1 + (0.015 * l50) / np.sqrt(20 + l50)
    sc = 1 + 0.045 * (cp1 + cp2) / 2
    shh = 1 + 0.015 * (cp1 + cp2) / 2 * t
    rt = -np.sin(np.deg2rad(2 * dtheta)) * rc
    dl, dc, dH = (L2 - L1) / sl, (cp2 - cp1) / sc, dHp / shh
    return np.sqrt(dl ** 2 + dc ** 2 + dH ** 2 + rt * dc * dH)


def delta_e2000(reference: np.ndarray, image: np.ndarray) -> np.ndarray:
    """Per-pixel CIEDE2000 between two (H, W, 3) linear Rec.709 images -> (H, W) float64."""
    return delta_E_CIE2000(linear_to_lab(reference), linear_to_lab(image))


def ssim_win_size(h: int, w: int) -> int:
    """skimage's default 7, or the largest odd size that fits a tiny image (>= 3)."""
    m = min(7, h, w)
    return m if m % 2 == 1 else m - 1


def ssim_map(reference: np.ndarray, image: np.ndarray) -> tuple[float, np.ndarray, int]:
    """(skimage mean SSIM, (H, W) SSIM map averaged over channels, win_size) on sRGB-encoded images."""
    from skimage.metrics import structural_similarity

    a = srgb_encode(reference).astype(np.float64)
    b = srgb_encode(image).astype(np.float64)
    win = ssim_win_size(*a.shape[:2])
    if win < 3:
        raise LookdevError(f"image is {a.shape[1]}x{a.shape[0]}: too small for SSIM (needs 3x3)")
    mssim, full = structural_similarity(a, b, win_size=win, data_range=1.0, channel_axis=-1, full=True)
    return float(mssim), np.asarray(full, np.float64).mean(axis=-1), win


@dataclass
class Comparison:
    """Scalar metrics over the mask plus the per-pixel ΔE map (H, W) float64 (NaN outside the mask)."""

    delta_e2000_mean: float
    delta_e2000_median: float
    delta_e2000_p95: float
    delta_e2000_max: float
    ssim: float
    mask_pixels: int
    delta_e_map: np.ndarray

    def scalars(self) -> dict[str, float | int]:
        return {k: v for k, v in self.__dict__.items() if k != "delta_e_map"}


def compare(reference: np.ndarray, image: np.ndarray, mask: np.ndarray | None = None) -> Comparison:
    """Compare a render with its photo inside ``mask`` ((H, W) bool; None = every pixel)."""
    reference = np.asarray(reference, np.float32)
    image = np.asarray(image, np.float32)
    if reference.shape != image.shape or reference.ndim != 3 or reference.shape[-1] != 3:
        raise LookdevError(f"cannot compare images of shapes {reference.shape} and {image.shape}")
    h, w = reference.shape[:2]
    mask = np.ones((h, w), bool) if mask is None else np.asarray(mask, bool)
    if mask.shape != (h, w):
        raise LookdevError(f"mask shape {mask.shape} does not match the image {(h, w)}")
    n = int(mask.sum())
    if n == 0:
        raise LookdevError("the mask is empty: no pixel to compare")
    if not np.all(np.isfinite(image)):
        raise LookdevError("the render has NaN or infinite pixels")
    de = delta_e2000(reference, image)
    inside = de[mask]
    _, smap, win = ssim_map(reference, image)
    pad = (win - 1) // 2
    interior = np.zeros_like(mask)
    interior[pad:h - pad, pad:w - pad] = True
    sel = mask & interior
    if not sel.any():  # a mask hugging the border: use it whole rather than report nothing
        sel = mask
    heat = np.where(mask, de, np.nan)
    return Comparison(
        delta_e2000_mean=float(inside.mean()), delta_e2000_median=float(np.median(inside)),
        delta_e2000_p95=float(np.percentile(inside, 95)), delta_e2000_max=float(inside.max()),
        ssim=float(smap[sel].mean()), mask_pixels=n, delta_e_map=heat)


def _magma(x: np.ndarray) -> np.ndarray:
    """x in [0, 1] (float64) -> (..., 3) 'magma' RGB: entry floor(256 x), 255 at 1 (matplotlib's
    ``Colormap.__call__`` rule for floats, so heat maps are the same as matplotlib draws them)."""
    from ._magma import MAGMA_DATA

    return np.asarray(MAGMA_DATA, np.float64)[np.minimum((np.asarray(x, np.float64) * 256).astype(np.int64), 255)]


def heat_map_rgb(delta_e_map: np.ndarray, vmax: float = HEAT_MAX) -> np.ndarray:
    """(H, W) ΔE (NaN outside the mask) -> (H, W, 3) float32 display RGB in [0, 1] ('magma', grey outside)."""
    d = np.asarray(delta_e_map, np.float64)
    rgb = _magma(np.clip(np.nan_to_num(d, nan=0.0) / vmax, 0.0, 1.0))
    rgb[~np.isfinite(d)] = (0.35, 0.35, 0.35)
    return rgb.astype(np.float32)


def colour_bar_svg(vmax: float = HEAT_MAX) -> bytes:
    """SVG bytes of the heat-map colour bar (90 x 260 px, 0 at the bottom, ``≥ vmax`` at the top),
    labelled in CIEDE2000 units: the magma gradient (33 stops) and six ticks. Text and numbers
    only, so the report needs no plotting library for it."""
    x0, y0, w, h = 8, 13, 24, 234
    stops = "".join(
        f'<stop offset="{i / 32:.5f}" stop-color="rgb({r * 100:.3f}%,{g * 100:.3f}%,{b * 100:.3f}%)"/>'
        for i, (r, g, b) in enumerate(_magma(np.linspace(0.0, 1.0, 33))))
    ticks = list(np.linspace(0.0, vmax, 6))
    labels = [f"{t:g}" for t in ticks[:-1]] + [f"≥{vmax:g}"]
    marks = "".join(
        f'<line x1="{x0 + w}" x2="{x0 + w + 4}" y1="{y0 + h * (1 - t / vmax):.2f}" y2="{y0 + h * (1 - t / vmax):.2f}" '
        f'stroke="black"/><text x="{x0 + w + 6}" y="{y0 + h * (1 - t / vmax) + 3:.2f}">{lab}</text>'
        for t, lab in zip(ticks, labels))
    svg = (f'<svg xmlns="http://www.w3.org/2000/svg" width="90" height="260" viewBox="0 0 90 260" '
           f'font-family="sans-serif" font-size="9">'
           f'<defs><linearGradient id="magma" x1="0" y1="1" x2="0" y2="0">{stops}</linearGradient></defs>'
           f'<rect x="{x0}" y="{y0}" width="{w}" height="{h}" fill="url(#magma)" stroke="black" stroke-width="0.8"/>'
           f'{marks}<text transform="translate(80 {y0 + h / 2}) rotate(-90)" text-anchor="middle">ΔE2000</text></svg>')
    return svg.encode("utf-8")

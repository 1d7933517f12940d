"""Image comparison for validation reports: CIEDE2000 (colour-science) and SSIM (scikit-image).

Definitions (the report's ``settings.metrics`` repeats them):

* Both images are (H, W, 3) float32 scene-linear Rec.709, compared **as they are**: the
  photo with its packet ``exposure`` applied (``packet.load_photo``), the render unscaled and
  composited over the photo's background (``RenderResult.picture()``: + (1 - coverage) times
  the dome radiance), so partly covered edge pixels mix food and sky as the photo does.
  No exposure or white-balance normalisation is fitted here.
* Lab: linear Rec.709 -> XYZ (colour-science, ITU-R BT.709 primaries, D65) -> CIE Lab with
  the D65 white point, where linear RGB (1, 1, 1) is the reference white (Y = 1, L* = 100).
  Values above 1 give L* > 100 (they are not clipped); negative values (noise, ringing) are
  clamped to 0 first.
* ΔE: per-pixel ``colour.delta_E(Lab_photo, Lab_render, method="CIE 2000")``; the report
  gives mean, median, 95th percentile and max over the mask.
* SSIM: ``skimage.metrics.structural_similarity`` on the sRGB-encoded images (IEC 61966-2-1,
  clipped to [0, 1]), ``data_range=1``, ``channel_axis=-1``, 7x7 uniform window (smaller for
  tiny images). The score is the mean of the full SSIM map over the mask pixels that are at
  least half a window from the border (skimage drops that border the same way, so a full
  mask gives exactly skimage's mean SSIM).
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


def linear_to_lab(rgb: np.ndarray) -> np.ndarray:
    """(..., 3) linear Rec.709 -> (..., 3) float64 CIE Lab (D65, RGB white 1.0 -> L* 100)."""
    import colour

    rgb = np.maximum(np.asarray(rgb, dtype=np.float64), 0.0)
    with colour.utilities.domain_range_scale("reference"):
        xyz = colour.RGB_to_XYZ(rgb, colour.RGB_COLOURSPACES["ITU-R BT.709"], illuminant=D65,
                                chromatic_adaptation_transform=None)
        return np.asarray(colour.XYZ_to_Lab(xyz, illuminant=D65), dtype=np.float64)


def delta_e2000(reference: np.ndarray, image: np.ndarray) -> np.ndarray:
    """Per-pixel CIEDE2000 between two (H, W, 3) linear Rec.709 images -> (H, W) float64."""
    import colour

    return np.asarray(colour.delta_E(linear_to_lab(reference), linear_to_lab(image), method="CIE 2000"),
                      dtype=np.float64)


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


def heat_map_rgb(delta_e_map: np.ndarray, vmax: float = HEAT_MAX) -> np.ndarray:
    """(H, W) ΔE (NaN outside the mask) -> (H, W, 3) float32 display RGB in [0, 1] ('magma', grey outside)."""
    from matplotlib import colormaps

    d = np.asarray(delta_e_map, np.float64)
    rgb = colormaps["magma"](np.clip(np.nan_to_num(d, nan=0.0) / vmax, 0.0, 1.0))[..., :3]
    rgb[~np.isfinite(d)] = (0.35, 0.35, 0.35)
    return rgb.astype(np.float32)


def colour_bar_png(vmax: float = HEAT_MAX) -> bytes:
    """PNG bytes of the heat-map colour bar (matplotlib), labelled in CIEDE2000 units."""
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib import cm, colors

    fig, ax = plt.subplots(figsize=(0.9, 2.6), dpi=100)
    fig.subplots_adjust(left=0.08, right=0.35, top=0.95, bottom=0.05)
    sm = cm.ScalarMappable(norm=colors.Normalize(0.0, vmax), cmap="magma")
    cb = fig.colorbar(sm, cax=ax)
    cb.set_label("ΔE2000", fontsize=8)
    cb.ax.tick_params(labelsize=7)
    ticks = list(np.linspace(0.0, vmax, 6))
    cb.set_ticks(ticks)
    cb.set_ticklabels([f"{t:g}" for t in ticks[:-1]] + [f"≥{vmax:g}"])
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    plt.close(fig)
    return buf.getvalue()

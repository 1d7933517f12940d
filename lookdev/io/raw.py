"""Camera RAW photos (packet colorspace ``camera_raw``) through rawpy / LibRaw (issue #17).

A RAW file is developed linearly: black level subtracted, no auto-brightness, no gamma, the
camera's own white balance (``AsShotNeutral`` / the maker notes) or the packet's
``raw_white_balance``, demosaiced by LibRaw (AHD), then the camera matrix LibRaw reads from the
file (DNG ``ColorMatrix1``, else its Adobe table) takes camera RGB to CIE XYZ (D65), and
colour-science takes XYZ to scene-linear Rec.709. Pixels at or above the sensor's white level
in any channel (one pixel either side, for the demosaic) are the photo's *clipped* mask: the
fitter never fits them (``packet.load_mask``).

The numbers are relative (LibRaw scales the white level to 1): the radiometric scale of a RAW
packet comes from ``lookdev packet calibrate`` (the chart's neutral patches) or from the
photo's ``exposure``.

rawpy is the optional extra ``pip install .[photos]``; without it a ``camera_raw`` photo is one
error line naming the file.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .errors import LookdevError

RAW_EXTENSIONS = (".dng", ".cr2", ".cr3", ".crw", ".nef", ".nrw", ".arw", ".srf", ".sr2", ".raf", ".orf",
                  ".rw2", ".pef", ".srw", ".x3f", ".3fr", ".iiq", ".erf", ".kdc", ".mef", ".mos", ".rwl")

# Share of the white level at or above which a raw sample counts as clipped (LibRaw's own
# highlight handling starts at the white level; a little margin catches sensors that saturate
# a few counts below their nominal white).
CLIP_SHARE = 0.995


def _rawpy(file: Path, key: str | None):
    try:
        import rawpy
    except ImportError:
        raise LookdevError("camera_raw photos need rawpy: pip install 'lookdev[photos]'", file=file, key=key) from None
    return rawpy


def _open(file: Path, key: str | None):
    rawpy = _rawpy(file, key)
    file = Path(file)
    if not file.is_file():
        raise LookdevError("RAW file does not exist", file=file, key=key)
    try:
        return rawpy.imread(str(file))
    except (rawpy.LibRawError, OSError, ValueError) as e:
        msg = e.args[0].decode() if e.args and isinstance(e.args[0], bytes) else str(e)
        raise LookdevError(f"LibRaw cannot read this RAW file ({msg})", file=file, key=key) from None


def raw_size(file: str | Path, key: str | None = None) -> tuple[int, int]:
    """(height, width) of the developed image, from the RAW header (no demosaic)."""
    with _open(Path(file), key) as r:
        s = r.sizes
        # LibRaw's flip 5/6 (portrait) swaps the output; we develop with user_flip=0 (as stored)
        return int(s.height), int(s.width)


def camera_matrix(r) -> np.ndarray:
    """(3, 3) float64 white-balanced camera RGB -> CIE XYZ (D65) of an open rawpy file.

    LibRaw's ``color_matrix`` (rgb_cam) takes white-balanced camera RGB to linear sRGB
    primaries, built from the file's XYZ -> camera matrix with its rows normalised so that
    white stays white (dcraw's convention); composing it with the sRGB primaries' RGB -> XYZ
    gives the camera -> XYZ matrix."""
    import colour

    rgb_cam = np.asarray(r.color_matrix, np.float64)[:3, :3]
    if not np.all(np.isfinite(rgb_cam)) or abs(np.linalg.det(rgb_cam)) < 1e-9:
        rgb_cam = np.eye(3)
    return colour.RGB_COLOURSPACES["sRGB"].matrix_RGB_to_XYZ @ rgb_cam


def read_raw(file: str | Path, key: str | None = None, white_balance=None) -> tuple[np.ndarray, np.ndarray]:
    """Develop a RAW file linearly. Returns (rgb, clipped): rgb (H, W, 3) float32 scene-linear
    Rec.709, RGB order, row 0 at the top, white level ~1; clipped (H, W) bool, True where the
    sensor clipped. ``white_balance``: optional (3,) multipliers for R, G, B (default: as shot)."""
    import colour

    file = Path(file)
    rawpy = _rawpy(file, key)
    with _open(file, key) as r:
        # developed with unit multipliers and the white balance applied here in float: LibRaw
        # clips at the white level *after* its multipliers, which would cut every photosite
        # brighter than white / multiplier (a red channel at x2 clips at half scale)
        kw = dict(gamma=(1, 1), no_auto_bright=True, output_bps=16, output_color=rawpy.ColorSpace.raw,
                  user_flip=0, highlight_mode=rawpy.HighlightMode.Clip, half_size=False, user_wb=[1.0, 1.0, 1.0, 1.0])
        try:
            # the sensor values and white level before postprocess (which scales LibRaw's copy)
            raw = np.array(r.raw_image_visible)
            white = float(r.white_level)
            cam = r.postprocess(**kw)
            M = camera_matrix(r)
            as_shot = np.asarray(r.camera_whitebalance, np.float64)[:3]
        except rawpy.LibRawError as e:
            msg = e.args[0].decode() if e.args and isinstance(e.args[0], bytes) else str(e)
            raise LookdevError(f"LibRaw cannot develop this RAW file ({msg})", file=file, key=key) from None
    wb = np.asarray(white_balance, np.float64) if white_balance is not None else as_shot
    if not (np.all(np.isfinite(wb)) and np.all(wb > 0)):
        raise LookdevError("the RAW file has no as-shot white balance; give raw_white_balance = [r, g, b]",
                           file=file, key=key)
    wb = wb / wb[1]
    cam = cam[..., :3].astype(np.float64) / 65535.0 * wb
    xyz = cam @ M.T
    rgb = colour.XYZ_to_RGB(xyz, colour.RGB_COLOURSPACES["ITU-R BT.709"], chromatic_adaptation_transform=None)
    clip = raw >= CLIP_SHARE * white
    if clip.ndim == 3:          # linear (already demosaiced) raw: per pixel, any channel
        clip = clip.any(-1)
    else:                       # Bayer: the demosaic spreads a clipped photosite to its neighbours
        from scipy.ndimage import binary_dilation

        clip = binary_dilation(clip, np.ones((3, 3), bool))
    h, w = rgb.shape[:2]
    if clip.shape != (h, w):    # margins LibRaw crops differently: nearest-neighbour to the output
        ys = np.minimum((np.arange(h) * clip.shape[0]) // h, clip.shape[0] - 1)
        xs = np.minimum((np.arange(w) * clip.shape[1]) // w, clip.shape[1] - 1)
        clip = clip[ys][:, xs]
    return np.asarray(rgb, np.float32), clip


def file_camera(file: str | Path) -> str | None:
    """The camera that took a photo, from its metadata: 'Make Model' (EXIF / TIFF tags, DNG
    UniqueCameraModel), or None when the file does not say (CR3, PNG, EXR without EXIF)."""
    file = Path(file)
    make = model = None
    if file.suffix.lower() in (".dng", ".tif", ".tiff", ".nef", ".cr2", ".arw", ".pef", ".orf", ".rw2", ".srw",
                               ".3fr", ".erf", ".iiq", ".kdc", ".mef", ".mos", ".nrw", ".sr2", ".srf", ".rwl"):
        try:
            import tifffile

            with tifffile.TiffFile(str(file)) as t:
                tags = t.pages[0].tags
                make = tags.get("Make").value if tags.get("Make") else None
                model = tags.get("Model").value if tags.get("Model") else None
                if model is None and tags.get("UniqueCameraModel"):
                    model = tags.get("UniqueCameraModel").value
        except Exception:  # not TIFF-based after all: fall through to OpenImageIO
            pass
    if make is None and model is None and file.suffix.lower() not in RAW_EXTENSIONS:
        import OpenImageIO as oiio

        inp = oiio.ImageInput.open(str(file))
        if inp is not None:
            spec = inp.spec()
            make, model = spec.getattribute("Make"), spec.getattribute("Model")
            inp.close()
    parts = [str(p).strip().strip("\x00") for p in (make, model) if p]
    return " ".join(p for p in parts if p) or None

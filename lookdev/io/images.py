"""Image input/output through OpenImageIO, and colour-space conversion to lin_rec709.

Every image handed to the renderer or the fitter is (H, W, 3) float32, channel order RGB,
scene-linear Rec.709 (``lin_rec709``), row 0 at the top.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .atomic import atomic_path
from .errors import LookdevError

# A declared size above this is refused before any pixel is read (a corrupt or hostile
# header must not make us allocate gigabytes).
MAX_PIXELS = 64 * 1024 * 1024

# camera_raw (issue #17): a camera RAW file developed by ``io.raw`` (rawpy), already lin_rec709
COLORSPACES = ("lin_rec709", "srgb", "acescg", "camera_raw")


def _oiio():
    import OpenImageIO as oiio  # imported lazily: it is heavy and only needed for I/O

    return oiio


def image_size(path: str | Path, key: str | None = None) -> tuple[int, int, int]:
    """Return (height, width, channels) from the file header without reading pixels."""
    oiio = _oiio()
    path = Path(path)
    if not path.is_file():
        raise LookdevError("image file does not exist", file=path, key=key)
    if path.stat().st_size == 0:
        raise LookdevError("image file is empty", file=path, key=key)
    inp = oiio.ImageInput.open(str(path))
    if inp is None:
        raise LookdevError(f"cannot read image: {oiio.geterror() or 'unknown format'}", file=path, key=key)
    try:
        spec = inp.spec()
        h, w, c = int(spec.height), int(spec.width), int(spec.nchannels)
    finally:
        inp.close()
    if h <= 0 or w <= 0 or c <= 0:
        raise LookdevError(f"image has no pixels ({w}x{h}x{c})", file=path, key=key)
    if h * w > MAX_PIXELS:
        raise LookdevError(f"declared image size {w}x{h} exceeds the limit of {MAX_PIXELS} pixels", file=path, key=key)
    return h, w, c


def read_image(path: str | Path, key: str | None = None) -> np.ndarray:
    """Read any image OpenImageIO reads as float32 (H, W, C), values as stored.

    8/16-bit integer files come back normalised to [0, 1]; half and float as stored.
    """
    oiio = _oiio()
    h, w, c = image_size(path, key)
    # values as stored: PNG/TIFF alpha is unassociated and must not be multiplied into RGB
    # (to_rgb drops alpha; a premultiplied, then sRGB-decoded colour would be wrong)
    config = oiio.ImageSpec()
    config.attribute("oiio:UnassociatedAlpha", 1)
    inp = oiio.ImageInput.open(str(path), config)
    if inp is None:
        raise LookdevError(f"cannot read image: {oiio.geterror() or 'unknown format'}", file=path, key=key)
    try:
        pixels = inp.read_image(0, 0, 0, c, "float")
        err = inp.geterror()
    finally:
        inp.close()
    if pixels is None or (err and pixels is None):
        raise LookdevError(f"cannot decode image: {err or 'truncated or corrupt'}", file=path, key=key)
    arr = np.asarray(pixels, dtype=np.float32)
    if arr.size != h * w * c:
        raise LookdevError("image is truncated or corrupt", file=path, key=key)
    arr = arr.reshape(h, w, c)
    if err:
        raise LookdevError(f"cannot decode image: {err}", file=path, key=key)
    return arr


def to_rgb(arr: np.ndarray) -> np.ndarray:
    """Drop alpha / extra channels; replicate grey. (H, W, C) -> (H, W, 3)."""
    c = arr.shape[-1]
    if c == 1 or c == 2:  # grey or grey+alpha
        return np.repeat(arr[..., :1], 3, axis=-1)
    return arr[..., :3]


def srgb_decode(v: np.ndarray) -> np.ndarray:
    """IEC 61966-2-1 sRGB EOTF (encoded -> linear)."""
    v = np.asarray(v, dtype=np.float32)
    return np.where(v <= 0.04045, v / 12.92, ((np.maximum(v, 0.04045) + 0.055) / 1.055) ** 2.4).astype(np.float32)


def _namespace(v):
    """jax.numpy for a JAX array or tracer, else numpy (this module never imports JAX itself)."""
    if type(v).__module__.split(".")[0] in ("jax", "jaxlib"):
        import jax.numpy as jnp

        return jnp
    return np


def srgb_encode(v, clip: bool = True):
    """IEC 61966-2-1 sRGB inverse EOTF (linear -> encoded), float32, NaN-safe.

    clip=True (images, metrics): clipped to [0, 1]. clip=False (the fit's residual): negatives
    count as 0, values above 1 follow the same curve (a highlight's error still counts).
    Takes numpy or JAX arrays and returns the same kind; the slope is bounded near 0 (linear toe).
    """
    xp = _namespace(v)
    v = xp.asarray(v, dtype=xp.float32)
    v = xp.clip(v, 0.0, 1.0) if clip else xp.maximum(v, 0.0)
    return xp.where(v <= 0.0031308, v * 12.92, 1.055 * xp.power(xp.maximum(v, 0.0031308), 1 / 2.4) - 0.055).astype(xp.float32)


def resize_area(img: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    """(H, W[, C]) float image to ``shape`` (h, w), float32: an exact box average for integer
    factors (matches the renderer's box filter of supersamples), else bilinear, antialiased when
    shrinking. Masks: resize as float, then threshold."""
    img = np.asarray(img)
    (H, W), (h, w) = img.shape[:2], tuple(shape)
    if (H, W) == (h, w):
        return img.astype(np.float32)
    if H % h == 0 and W % w == 0:
        fy, fx = H // h, W // w
        return img.reshape(h, fy, w, fx, *img.shape[2:]).mean(axis=(1, 3), dtype=np.float64).astype(np.float32)
    from skimage.transform import resize

    down = h < H or w < W
    return resize(img.astype(np.float32), (h, w) + img.shape[2:], order=1, anti_aliasing=down,
                  preserve_range=True).astype(np.float32)


def to_lin_rec709(rgb: np.ndarray, colorspace: str) -> np.ndarray:
    """Convert (..., 3) RGB in ``colorspace`` to scene-linear Rec.709 (colour-science for ACEScg)."""
    if colorspace in ("lin_rec709", "camera_raw"):
        return rgb.astype(np.float32)
    if colorspace == "srgb":
        return srgb_decode(rgb)
    if colorspace == "acescg":
        import colour

        out = colour.RGB_to_RGB(
            rgb, colour.RGB_COLOURSPACES["ACEScg"], colour.RGB_COLOURSPACES["ITU-R BT.709"],
            chromatic_adaptation_transform="CAT02",
        )
        return np.asarray(out, dtype=np.float32)
    raise ValueError(f"unknown colorspace {colorspace!r}")


def write_exr(path: str | Path, rgb: np.ndarray, metadata: dict[str, str] | None = None, half: bool = False,
              alpha: np.ndarray | None = None) -> Path:
    """Write (H, W, 3) float32 linear RGB as an OpenEXR file, atomically, with string metadata.

    ``alpha`` (H, W) in [0, 1] adds an A channel (channels R, G, B, A; OpenImageIO's
    ``alpha_channel`` = 3). EXR colour is associated (premultiplied) with its alpha, as
    compositors (Nuke, OIIO) expect: pass RGB already multiplied by alpha.
    """
    oiio = _oiio()
    rgb = np.asarray(rgb, dtype=np.float32)
    if alpha is not None:
        rgb = np.concatenate([rgb[..., :3], np.asarray(alpha, np.float32)[..., None]], axis=-1)
    rgb = np.ascontiguousarray(rgb)
    h, w, c = rgb.shape
    spec = oiio.ImageSpec(w, h, c, "half" if half else "float")
    if alpha is not None:
        spec.channelnames = ("R", "G", "B", "A")
        spec.alpha_channel = 3
    else:
        spec.channelnames = ("R", "G", "B")[:c] if c <= 3 else tuple(f"C{i}" for i in range(c))
    spec.attribute("compression", "zip")
    for k, v in (metadata or {}).items():
        spec.attribute(f"lookdev:{k}", str(v))
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise LookdevError(f"cannot write image: {oiio.geterror()}", file=path)
        ok = out.write_image(rgb)
        out.close()
        if not ok:
            raise LookdevError(f"cannot write image: {oiio.geterror()}", file=path)
    return Path(path)


def write_png(path: str | Path, rgb_linear: np.ndarray, exposure: float = 0.0, encoded: bool = False) -> Path:
    """Write an 8-bit sRGB preview PNG of a linear image (or of already-encoded values), atomically."""
    oiio = _oiio()
    img = np.asarray(rgb_linear, dtype=np.float32)
    if not encoded:
        img = srgb_encode(img * (2.0 ** exposure))
    img8 = np.ascontiguousarray((np.clip(img, 0, 1) * 255.0 + 0.5).astype(np.uint8))
    h, w = img8.shape[:2]
    c = img8.shape[2] if img8.ndim == 3 else 1
    spec = oiio.ImageSpec(w, h, c, "uint8")
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise LookdevError(f"cannot write image: {oiio.geterror()}", file=path)
        out.write_image(img8)
        out.close()
    return Path(path)

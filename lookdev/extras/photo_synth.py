"""Synthetic *camera* photo packets (issue #17): a ColorChecker card rendered by lookdev, a known
camera response, 16-bit TIFF / JPEG / DNG files. Used by tests/test_photos.py and
benchmarks/calibrate.py.

The scene (mm): a translucent sphere (radius 10) at the origin, lit by a distant key and a dome;
fit and holdout photos look at it from +z. The chart photo looks from further back and also
shows a ColorChecker Classic card (21 x 14 mm patch grid, 6 x 4 patches) beside the sphere,
facing the camera, out of the sphere's shadow. The card is rendered by lookdev as a white
Lambertian box; a Lambertian patch of albedo rho reads rho * E/pi, so each pixel of the white
render is multiplied by the chart's albedo averaged over the pixel (4 x 4 subsamples), the
albedo being the chart's published linear Rec.709 reflectance (``tools.calibrate.reference_rgb``).
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..io.atomic import atomic_path
from ..io.errors import LookdevError

KEY = {"kind": "distant", "direction": [-0.5, -0.5, -1.0], "color": [1.0, 1.0, 1.0], "intensity": 2.6}
DOME = {"kind": "dome", "color": [1.0, 1.0, 1.0], "intensity": 0.08}
LIGHTS = [KEY, DOME]
# the chart: patch grid centre, pitch and patch side (mm); the card is the grid plus a border
CHART_CENTRE = (24.0, 0.0, 0.6)      # front face of the card box (z = 0.6)
PITCH, PATCH, BORDER = 3.5, 2.8, 1.2
CHART_PHOTO_CAMERA = {"position": [11.0, 0.0, 100.0], "look_at": [11.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0}
FIT_CAMERAS = [
    {"position": [0.0, 0.0, 60.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0},
    {"position": [30.0, 10.0, 50.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0},
    {"position": [-35.0, 15.0, 45.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0},
]


def white_card_preset():
    """A white Lambertian preset (albedo 1, nothing else) for the chart card."""
    from ..io.preset import Preset, default_preset, with_values

    p: Preset = default_preset()
    return with_values(p, {"diffuse.color": np.ones(3), "diffuse.softening": np.float64(0.0),
                           "scatter.amount": np.float64(0.0), "gummi.amount": np.float64(0.0),
                           "reflection.strength": np.float64(0.0), "specular.strength": np.float64(0.0)})


def grid_corners_world() -> np.ndarray:
    """(4, 3) world corners of the patch grid: top-left (dark skin), top-right, bottom-right, bottom-left."""
    cx, cy, cz = CHART_CENTRE
    hw, hh = 3 * PITCH, 2 * PITCH
    return np.array([[cx - hw, cy + hh, cz], [cx + hw, cy + hh, cz], [cx + hw, cy - hh, cz], [cx - hw, cy - hh, cz]])


def _pixel_rays(camera: dict, h: int, w: int, sub: int = 1):
    """World ray directions of (h*sub, w*sub) subpixels of a pinhole camera (the packet convention)."""
    pos, look, up = (np.asarray(camera[k], np.float64) for k in ("position", "look_at", "up"))
    fwd = (look - pos) / np.linalg.norm(look - pos)
    right = np.cross(fwd, up); right /= np.linalg.norm(right)
    true_up = np.cross(right, fwd)
    t = np.tan(np.radians(camera["fov_y_deg"]) / 2)
    ys = 1 - (np.arange(h * sub) + 0.5) / (h * sub) * 2
    xs = (np.arange(w * sub) + 0.5) / (w * sub) * 2 - 1
    X, Y = np.meshgrid(xs * t * w / h, ys * t)
    return pos, X[..., None] * right + Y[..., None] * true_up + fwd


def chart_albedo(camera: dict, h: int, w: int, card_albedo: float = 0.03, sub: int = 4) -> np.ndarray:
    """(h, w, 3) chart albedo seen through ``camera`` on the card plane (box average of sub^2
    subsamples); pixels off the patches get ``card_albedo`` (the black frame; off the card the
    white render they multiply is 0)."""
    from ..tools.calibrate import reference_rgb

    ref = reference_rgb()
    pos, d = _pixel_rays(camera, h, w, sub)
    cx, cy, cz = CHART_CENTRE
    t = (cz - pos[2]) / d[..., 2]
    px, py = pos[0] + t * d[..., 0] - cx, pos[1] + t * d[..., 1] - cy
    col = np.floor((px + 3 * PITCH) / PITCH).astype(int)
    row = np.floor((2 * PITCH - py) / PITCH).astype(int)
    inside = (col >= 0) & (col < 6) & (row >= 0) & (row < 4)
    fx = px + 3 * PITCH - (col + 0.5) * PITCH
    fy = 2 * PITCH - py - (row + 0.5) * PITCH
    on_patch = inside & (np.abs(fx) <= PATCH / 2) & (np.abs(fy) <= PATCH / 2)
    idx = np.clip(row, 0, 3) * 6 + np.clip(col, 0, 5)
    alb = np.where(on_patch[..., None], ref[idx], card_albedo)
    return alb.reshape(h, sub, w, sub, 3).mean(axis=(1, 3))


@dataclass
class CameraResponse:
    """A camera's response to scene-linear Rec.709 radiance: camera = clip(gain * wb * (M @ rgb)
    + noise, 0, 1). ``matrix`` has cross-talk (rows sum to 1), ``wb`` per-channel, ``noise``
    the standard deviation of Gaussian read noise plus ``shot`` * sqrt(value) shot noise."""

    matrix: np.ndarray = field(default_factory=lambda: np.array([[0.78, 0.17, 0.05],
                                                                 [0.10, 0.80, 0.10],
                                                                 [0.03, 0.22, 0.75]]))
    gain: float = 0.85
    wb: tuple[float, float, float] = (0.62, 1.0, 0.8)
    noise: float = 0.0015
    shot: float = 0.002
    make: str = "Lookdev"
    model: str = "Synthetic One"
    seed: int = 0

    def apply(self, rgb: np.ndarray, seed_offset: int = 0) -> np.ndarray:
        rng = np.random.default_rng(self.seed + seed_offset)
        cam = self.gain * np.asarray(self.wb) * (np.asarray(rgb, np.float64) @ self.matrix.T)
        cam = cam + rng.normal(0.0, 1.0, cam.shape) * (self.noise + self.shot * np.sqrt(np.maximum(cam, 0.0)))
        return np.clip(cam, 0.0, 1.0).astype(np.float32)


def write_camera_file(path: str | Path, cam: np.ndarray, make: str, model: str, fmt: str) -> Path:
    """Write camera values in [0, 1] as a 16-bit TIFF (linear) or a JPEG (sRGB-encoded, quality 95),
    with EXIF Make / Model, atomically."""
    import OpenImageIO as oiio

    from ..io.images import srgb_encode

    img = np.asarray(cam, np.float32)
    if fmt == "jpeg":
        img = srgb_encode(img)
    h, w, _ = img.shape
    spec = oiio.ImageSpec(w, h, 3, "uint16" if fmt == "tiff" else "uint8")
    spec.attribute("Make", make)
    spec.attribute("Model", model)
    if fmt == "jpeg":
        spec.attribute("Compression", "jpeg:95")
        spec.attribute("jpeg:subsampling", "4:4:4")   # no chroma subsampling: small patches keep their colour
    with atomic_path(path) as tmp:
        out = oiio.ImageOutput.create(str(tmp))
        if out is None or not out.open(str(tmp), spec):
            raise LookdevError(f"cannot write image: {oiio.geterror()}", file=path)
        out.write_image(np.ascontiguousarray(img))
        out.close()
    return Path(path)


def write_linear_dng(path: str | Path, cam: np.ndarray, color_matrix: np.ndarray, as_shot_neutral, model: str,
                     black: int = 1024, white: int = 65000) -> Path:
    """A minimal LinearRaw DNG (PhotometricInterpretation 34892, 3 samples, 16 bit) of camera
    values ``cam`` in [0, 1] *before* white balance: DNGVersion 1.4, UniqueCameraModel,
    ColorMatrix1 (XYZ -> camera, D65 = CalibrationIlluminant1 21), AsShotNeutral, BlackLevel,
    WhiteLevel (Adobe DNG Specification 1.4, chapter 6). LibRaw must be at least 22 px a side."""
    import tifffile

    def srat(v):
        return [x for a in np.asarray(v, np.float64).ravel() for x in (int(round(a * 1e6)), 1_000_000)]

    data = np.round(black + np.clip(cam, 0, 1) * (white - black)).astype(np.uint16)
    tags = [(50706, "B", 4, (1, 4, 0, 0), True), (50707, "B", 4, (1, 1, 0, 0), True),
            (50708, "s", 0, model, True), (50721, "2i", 9, srat(color_matrix), True),
            (50778, "H", 1, 21, True), (50728, "2I", 3, srat(as_shot_neutral), True),
            (50714, "H", 3, (black,) * 3, True), (50717, "H", 3, (white,) * 3, True)]
    with atomic_path(path) as tmp:
        tifffile.imwrite(str(tmp), data, photometric=34892, planarconfig="contig", extratags=tags, subfiletype=0)
    return Path(path)


def render_linear_packets(folder: str | Path, preset, size: int = 64, chart_size: int = 128, quality: str = "draft"):
    """Write ``folder/linear``: the sphere packet with float EXR photos rendered by lookdev from
    ``preset`` (fit-0, fit-1, holdout-2 at ``size``^2, and ``chart`` at ``chart_size``^2 showing
    the ColorChecker card too, role holdout, its mask the sphere alone). Returns (packet folder,
    {photo: linear image}, {photo: mask})."""
    import trimesh

    from ..io.packet import load_packet
    from ..tools.rendering import render
    from .synth import SynthObject, SynthPhoto, write_packet

    folder = Path(folder)
    sphere = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    names = ["fit-0", "fit-1", "holdout-2", "chart"]
    cams = FIT_CAMERAS + [CHART_PHOTO_CAMERA]
    sizes = [size] * 3 + [chart_size]
    roles = ["fit", "fit", "holdout", "holdout"]
    geo = write_packet(folder / "_geometry", "photo-synth", [SynthObject("ball", sphere, "food")],
                       [SynthPhoto(n, c, LIGHTS, size=(s, s), role=r) for n, c, s, r in zip(names, cams, sizes, roles)])
    pk = load_packet(geo)
    images, masks = {}, {}
    for n in names:
        res = render(pk, n, {"food": preset}, quality=quality)
        images[n], masks[n] = res.image, res.coverage >= 0.5
    # the card: a white Lambertian box rendered alone, times the chart's albedo per pixel
    hw, hh = 3 * PITCH + BORDER, 2 * PITCH + BORDER
    card = trimesh.creation.box(extents=(2 * hw, 2 * hh, 1.2))
    card.apply_translation((CHART_CENTRE[0], CHART_CENTRE[1], CHART_CENTRE[2] - 0.6))
    cpk = load_packet(write_packet(folder / "_card", "photo-synth-card", [SynthObject("card", card, "card")],
                                   [SynthPhoto("chart", CHART_PHOTO_CAMERA, LIGHTS, size=(chart_size, chart_size))]))
    cres = render(cpk, "chart", {"card": white_card_preset()}, quality=quality)
    alb = chart_albedo(CHART_PHOTO_CAMERA, chart_size, chart_size)
    cov = cres.coverage[..., None]
    images["chart"] = (images["chart"] * (1 - cov) + cres.image * alb).astype(np.float32)
    out = write_packet(folder / "linear", "photo-synth", [SynthObject("ball", sphere, "food")],
                       [SynthPhoto(n, c, LIGHTS, image=images[n], mask=masks[n], role=r)
                        for n, c, r in zip(names, cams, roles)])
    return out, images, masks


def write_camera_packet(folder: str | Path, linear: str | Path, images: dict, camera: CameraResponse,
                        fmt: str = "tiff", chart_entry: bool = True, cameras: dict | None = None) -> Path:
    """Copy the linear packet to ``folder`` with every photo "shot" through ``camera`` and
    written as ``fmt`` (tiff: 16-bit linear, colorspace lin_rec709; jpeg: sRGB, colorspace srgb;
    dng: LinearRaw, colorspace camera_raw). ``chart_entry`` adds the chart photo's
    ``[[photos.chart]]`` (position, normal). ``cameras`` {photo: CameraResponse} overrides one
    photo's camera (the two-camera error)."""
    import shutil

    from ..io.packet import write_packet_toml
    from ..io.validate import read_toml

    folder, linear = Path(folder), Path(linear)
    if folder.exists():
        shutil.rmtree(folder)
    shutil.copytree(linear, folder, ignore=shutil.ignore_patterns("*.exr", "packet.toml"))
    data = read_toml(linear / "packet.toml", "packet.toml")
    ext = {"tiff": "tif", "jpeg": "jpg", "dng": "dng"}[fmt]
    for i, p in enumerate(data["photos"]):
        cam = (cameras or {}).get(p["name"], camera)
        rel = f"photos/{p['name']}.{ext}"
        if fmt == "dng":
            # the sensor's values (its channel sensitivities are ``wb``; it clips before any white
            # balance); AsShotNeutral is its response to white, which LibRaw divides out
            write_linear_dng(folder / rel, cam.apply(images[p["name"]], seed_offset=i), np.eye(3),
                             np.asarray(cam.wb) / max(cam.wb), f"{cam.make} {cam.model}")
            p["colorspace"] = "camera_raw"
        else:
            write_camera_file(folder / rel, cam.apply(images[p["name"]], seed_offset=i), cam.make, cam.model, fmt)
            p["colorspace"] = "srgb" if fmt == "jpeg" else "lin_rec709"
        p["file"] = rel
        if p["name"] == "chart" and chart_entry:
            p["chart"] = [{"position": list(CHART_CENTRE), "normal": [0.0, 0.0, 1.0]}]
    write_packet_toml(folder / "packet.toml", data)
    return folder

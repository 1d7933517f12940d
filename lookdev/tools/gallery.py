"""Preset gallery on a default food-photography rig (``lookdev gallery``) and turntable strips
(lighting chapter sections 2, 4 and 5: a softbox key, reflection cards, a restrained set).

The rig follows the lighting chapter: a soft rectangular key (softbox) from the upper left
front, a large dim fill from the right with its scatter turned down (§3.1), a soft back
light that carries scatter and Gummi through the food (§1 "a soft backlight hints that fruits
and vegetables are plump and juicy"), an extra white reflection card for secondary highlights
(§4), and a faint dome. Everything is placed in multiples of the object's radius, so the
irradiance is the same whatever the food's real size; the food itself keeps its real size
(``[provenance] gallery_size`` in mm, default 50), so scatter distances read as they should.

The shape comes from ``[provenance] gallery_shape``: sphere (default) | ellipsoid | rod |
slab | puck | wedge | roll. All shapes are closed meshes (translucency needs them); ``roll`` is a
torn bread roll, an ellipsoid cut by a plane (``roll_cut_plane``), its flat cut the crumb's torn face.

Renders are scene-linear Rec.709 (H, W, 3) float32; sheets are written as sRGB PNG with a
soft shoulder above 0.8 so wet highlights roll off instead of clipping flat.
"""
from __future__ import annotations

import tempfile
from pathlib import Path
from typing import Sequence

import numpy as np

from ..io.atomic import atomic_path
from ..io.errors import LookdevError
from ..io.preset import Preset, load_preset

SHAPES = ("sphere", "ellipsoid", "rod", "slab", "puck", "wedge", "roll")
ROLL_CUT = 0.2        # the roll's cut: z = ROLL_CUT on the unit ellipsoid (1, 0.72, 0.72) (keeps ~64 %)
ROLL_TURN = -55.0     # degrees about +Y: turns the cut face toward the camera's left, crust on the right
BACKDROP = 0.07          # linear grey behind the food: a restrained set so the food pops (lighting §5)
DEFAULT_SIZE_MM = 50.0


# --------------------------------------------------------------------------- shapes

def shape_mesh(kind: str = "sphere", size: float = 50.0, subdivisions: int = 4):
    """A closed, consistently wound trimesh of ``kind`` whose longest bounding-box side is ``size``,
    centred (bounding box) at the origin, +Y up."""
    import trimesh

    q, faces = _raw_shape(kind, subdivisions)
    centre, scale = _fit_box(q, size)
    return trimesh.Trimesh(vertices=(q - centre) * scale, faces=faces, process=False)


def _fit_box(q, size):
    """(centre, scale) that centre the points' bounding box and make its longest side ``size``."""
    return 0.5 * (q.min(0) + q.max(0)), size / np.ptp(q, axis=0).max()


def _raw_shape(kind: str, subdivisions: int):
    """The shape's vertices (V,3) float64 before centring and scaling, and its faces (F,3)."""
    import trimesh

    if kind not in SHAPES:
        raise LookdevError(f"unknown gallery shape {kind!r} ({' | '.join(SHAPES)})", key="provenance.gallery_shape")
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    p = np.asarray(m.vertices, np.float64)

    def boxy(p, e):  # per-axis |p|^e keeps the topology and winding (monotone in each axis)
        return np.sign(p) * np.abs(p) ** np.asarray(e)

    if kind == "ellipsoid":
        q = p * [1.0, 0.72, 0.72]
    elif kind == "rod":
        q = boxy(p, [0.55, 1.0, 1.0]) * [1.0, 0.27, 0.27]
    elif kind == "slab":
        q = boxy(p, [0.4, 0.45, 0.4]) * [1.0, 0.28, 0.72]
    elif kind == "puck":
        q = boxy(p, [1.0, 0.35, 1.0]) * [1.0, 0.42, 1.0]
    elif kind == "wedge":
        h = 0.6
        q = boxy(p, [0.45, 0.45, 0.45]) * [1.0, h, 0.62]
        f = 0.6 + 0.4 * q[:, 0]  # taper the height to a thin edge at -x, keep the base flat
        q[:, 1] = (q[:, 1] + h) * f - h
        q = turn_y(q, -35.0)     # turn the thick rind end toward the camera
    elif kind == "roll":
        # the cap beyond the plane z = ROLL_CUT projected onto it: the cap is a graph over the
        # plane, so the projection keeps the winding and the mesh closed; the flat disc is the cut
        q = p * [1.0, 0.72, 0.72]
        q[:, 2] = np.minimum(q[:, 2], ROLL_CUT)
        q = turn_y(q, ROLL_TURN)
    else:
        q = p
    return q, np.asarray(m.faces)


def turn_y(q, deg: float):
    """Points (N,3) float64 turned by ``deg`` degrees about +Y, as the shapes turn (wedge, roll)."""
    a = np.radians(deg)
    c, s_ = np.cos(a), np.sin(a)
    return np.asarray(q, np.float64) @ np.array([[c, 0.0, -s_], [0.0, 1.0, 0.0], [s_, 0.0, c]])


def roll_cut_plane(size: float = 50.0, subdivisions: int = 4) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(point, unit outward normal) of the ``roll`` shape's cut plane in its object space at
    ``size`` (longest side, mm): what a ``[crumb]`` preset's plane_point / plane_normal are for the
    gallery roll (materials/bread-crumb.toml)."""
    centre, scale = _fit_box(_raw_shape("roll", subdivisions)[0], size)
    pt, nrm = turn_y(np.array([[0.0, 0.0, ROLL_CUT], [0.0, 0.0, 1.0]]), ROLL_TURN)
    return tuple(float(x) for x in (pt - centre) * scale), tuple(float(x) for x in nrm)


# --------------------------------------------------------------------------- rig

def rig_lights(radius: float, kind: str = "gallery") -> tuple[list[dict], list[dict]]:
    """(lights, cards) dicts in packet form for an object of bounding radius ``radius``.

    ``kind``: "gallery" (key, fill, back, card, dome); "key" (the softbox key alone: one card
    reflection, to measure highlights); "backlit" (one soft rect straight behind the object,
    facing the camera: to measure how far scatter and Gummi carry light to the dark side).
    Every kind has the same lights and cards (the unused ones at intensity 0), so all three
    share one shading compile.
    """
    if kind not in ("gallery", "key", "backlit"):
        raise LookdevError(f"unknown rig {kind!r} (gallery | key | backlit)", key="rig")
    R = float(radius)
    o = [0.0, 0.0, 0.0]
    on = lambda *kinds: 1.0 if kind in kinds else 0.0  # noqa: E731
    back_pos = [0.0, 0.0, -5 * R] if kind == "backlit" else [1.5 * R, 3 * R, -5 * R]
    lights = [
        # softbox key, upper left front: soft wrap, broad sharp-edged card reflection (wet look)
        {"kind": "rect", "position": [-3 * R, 4 * R, 3 * R], "look_at": o, "up": [0.0, 1.0, 0.0],
         "size": [3 * R, 3 * R], "color": [1.0, 0.97, 0.92], "intensity": 7.0 * on("gallery", "key")},
        # large dim fill from the right; its scatter turned down (lighting §3.1)
        {"kind": "rect", "position": [6 * R, 0.5 * R, 3 * R], "look_at": o, "up": [0.0, 1.0, 0.0],
         "size": [5 * R, 5 * R], "color": [0.92, 0.96, 1.0], "intensity": 0.6 * on("gallery"), "scatter": 0.4,
         "gummi": 0.0},
        # soft back light above and behind: translucency (scatter + Gummi), a rim
        {"kind": "rect", "position": back_pos, "look_at": o, "up": [0.0, 1.0, 0.0],
         "size": [2.5 * R, 2.5 * R], "color": [1.0, 0.95, 0.88], "intensity": 9.0 * on("gallery", "backlit")},
        {"kind": "dome", "color": [1.0, 1.0, 1.0], "intensity": 0.06 * on("gallery")},
    ]
    cards = [  # white bounce card front right: secondary highlights (lighting §4)
        {"shape": "rect", "position": [3 * R, 2 * R, 4.5 * R], "look_at": o, "up": [0.0, 1.0, 0.0],
         "size": [2.5 * R, 1.6 * R], "color": [1.0, 1.0, 1.0], "intensity": 2.5 * on("gallery")},
    ]
    return lights, cards


def camera_for(radius: float, azimuth_deg: float = 0.0, elevation_deg: float = 18.0) -> dict:
    """Pinhole camera framing a bounding sphere of ``radius`` (fills ~75 % of the frame)."""
    D = 5.0 * radius
    a, e = np.radians(azimuth_deg), np.radians(elevation_deg)
    pos = [float(D * np.cos(e) * np.sin(a)), float(D * np.sin(e)), float(D * np.cos(e) * np.cos(a))]
    return {"position": pos, "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0}


def rig_packet(folder: str | Path, shape: str = "sphere", size_mm: float = DEFAULT_SIZE_MM, px: int = 160,
               frames: int = 1, rig: str = "gallery", slot: str = "food") -> Path:
    """Write a packet with one object (slot ``slot``) on the rig; ``frames`` photos orbit the camera
    around +Y (photo names ``f00``, ``f01``, ...). Lengths in mm."""
    from ..extras.synth import SynthObject, SynthPhoto, write_packet

    mesh = shape_mesh(shape, size_mm)
    R = float(np.linalg.norm(mesh.vertices, axis=1).max())  # frame and light the bounding sphere
    lights, cards = rig_lights(R, rig)
    photos = [SynthPhoto(f"f{i:02d}", camera_for(R, 360.0 * i / max(frames, 1)), lights, size=(px, px), cards=cards)
              for i in range(frames)]
    folder = write_packet(folder, f"gallery-{shape}", [SynthObject("food", mesh, slot)], photos, units="mm",
                          description=f"lookdev gallery rig ({rig}), {shape} {size_mm:g} mm")
    return folder


def gallery_hints(preset: Preset) -> tuple[str, float]:
    """(shape, size in mm) from ``[provenance] gallery_shape`` / ``gallery_size`` (mm)."""
    pv = preset.provenance
    shape = str(pv.get("gallery_shape", "sphere"))
    if shape not in SHAPES:
        raise LookdevError(f"unknown gallery shape {shape!r} ({' | '.join(SHAPES)})", file=preset.file,
                           key="provenance.gallery_shape")
    try:
        size = float(pv.get("gallery_size", DEFAULT_SIZE_MM))
    except (TypeError, ValueError):
        raise LookdevError("gallery_size must be a number (mm)", file=preset.file, key="provenance.gallery_size") from None
    if not (size > 0 and np.isfinite(size)):
        raise LookdevError("gallery_size must be > 0 (mm)", file=preset.file, key="provenance.gallery_size")
    return shape, size


# --------------------------------------------------------------------------- rendering

def quality_settings(name):
    """'preview' | 'draft' | 'final' | a RenderSettings -> RenderSettings (shading.settings names them)."""
    from ..shading.settings import RenderSettings

    return RenderSettings.named(name)


CANON_MM = 50.0  # every food is rendered on one canonical mesh per shape, its preset scaled to match


def scaled_preset(preset: Preset, factor: float) -> Preset:
    """``preset`` with every length multiplied by ``factor`` (falloffs divided): rendering it on an
    object ``factor`` times the food's real size, with the rig scaled too, gives the same image as
    the real size (radiance is invariant under a uniform scaling of the whole scene)."""
    import dataclasses

    from ..io.preset import SPECS

    if factor == 1.0:
        return preset
    vals = {}
    for k, v in preset.values.items():
        s = factor ** SPECS[k].length
        vals[k] = tuple(x * s for x in v) if isinstance(v, tuple) else v * s
    return dataclasses.replace(preset, values=vals)


class Rig:
    """Packets of the rig, written once per (shape, px, frames, rig) in a temp folder, and a render cache.

    ``quality``: 'preview' | 'draft' | 'final' | a shading.RenderSettings. Each food is rendered on the
    shape's canonical mesh (CANON_MM) with its preset's lengths scaled by CANON_MM / real size
    (:func:`scaled_preset`), so shadow maps and the shading compile are shared by all foods of
    one shape. Use as a context manager (or call close()) to delete the temp folder.
    """

    def __init__(self, quality="draft"):
        from .rendering import RenderCache

        self.quality = quality_settings(quality)
        self._tmp = tempfile.TemporaryDirectory(prefix="lookdev-gallery-")
        self._packets: dict = {}
        self.cache = RenderCache()

    def packet(self, shape, size_mm, px, frames=1, rig="gallery"):
        from ..io.packet import load_packet

        key = (shape, float(size_mm), int(px), int(frames), rig)
        if key not in self._packets:
            d = Path(self._tmp.name) / f"p{len(self._packets):03d}"
            self._packets[key] = load_packet(rig_packet(d, shape, size_mm, px, frames, rig))
        return self._packets[key]

    def results(self, preset: Preset, px: int, frames: int = 1, rig: str = "gallery", shape: str | None = None,
                size_mm: float | None = None) -> list:
        """RenderResult per frame (image: food only, background 0; coverage)."""
        from .rendering import render

        s, z = gallery_hints(preset)
        z = float(size_mm or z)
        pk = self.packet(shape or s, CANON_MM, px, frames, rig)
        bound = {"food": scaled_preset(preset.converted("mm"), CANON_MM / z)}
        return [render(pk, ph.name, bound, quality=self.quality, cache=self.cache) for ph in pk.photos]

    def render(self, preset: Preset, px: int, frames: int = 1, rig: str = "gallery", shape: str | None = None,
               size_mm: float | None = None) -> list[np.ndarray]:
        """Linear renders (px, px, 3) float32 of ``preset``, one per frame, backdrop composited."""
        return [composite(r.image, r.coverage) for r in self.results(preset, px, frames, rig, shape, size_mm)]

    def close(self):
        self._tmp.cleanup()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def composite(image: np.ndarray, coverage: np.ndarray, backdrop: float = BACKDROP) -> np.ndarray:
    """Food over a neutral backdrop: image (H,W,3) has background 0, so add backdrop*(1-coverage)."""
    return (image + backdrop * (1.0 - np.clip(coverage, 0, 1))[..., None]).astype(np.float32)


def turntable_strip(preset: Preset | str | Path, frames: int = 8, size: int = 96, as_frames: bool = False,
                    rig: Rig | None = None):
    """Camera orbits the food (lights fixed) in ``frames`` steps: (size, size*frames, 3) float32 linear,
    or the list of frames when ``as_frames``."""
    if frames < 1:
        raise LookdevError("frames must be >= 1", key="frames")
    p = preset if isinstance(preset, Preset) else load_preset(preset)
    if rig is not None:
        fr = rig.render(p, size, frames=frames)
    else:
        with Rig() as r:
            fr = r.render(p, size, frames=frames)
    return fr if as_frames else np.concatenate(fr, axis=1)


# --------------------------------------------------------------------------- sheets

def display(rgb: np.ndarray) -> np.ndarray:
    """Linear -> sRGB-encoded [0, 1] with a soft shoulder above 0.8 (highlights roll off)."""
    from ..io.images import srgb_encode

    x = np.maximum(np.asarray(rgb, np.float32), 0.0)
    knee = 0.8
    x = np.where(x < knee, x, knee + (1.0 - knee) * np.tanh((x - knee) / (1.0 - knee)))
    return srgb_encode(x)


def contact_sheet(tiles: Sequence[Sequence[np.ndarray]], labels: Sequence[Sequence[str]], out: str | Path,
                  label_px: int = 18, pad: int = 4) -> Path:
    """Write rows of linear tiles (each (h, w, 3)) with a label under each, as an sRGB PNG, atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [list(r) for r in tiles]
    if not rows or not any(rows):
        raise LookdevError("nothing to put on the sheet", file=out)
    th = max(t.shape[0] for r in rows for t in r)
    tw = max(t.shape[1] for r in rows for t in r)
    ncol = max(len(r) for r in rows)
    cw, ch = tw + pad, th + label_px + pad
    H, W = ch * len(rows) + pad, cw * ncol + pad
    sheet = np.full((H, W, 3), 0.16, np.float32)
    for i, r in enumerate(rows):
        for j, t in enumerate(r):
            y, x = pad + i * ch, pad + j * cw
            sheet[y:y + t.shape[0], x:x + t.shape[1]] = display(t)
    dpi = 100
    fig = plt.figure(figsize=(W / dpi, H / dpi), dpi=dpi)
    ax = fig.add_axes([0, 0, 1, 1])
    ax.imshow(sheet, interpolation="nearest")
    ax.set_axis_off()
    for i, r in enumerate(labels):
        for j, s in enumerate(r):
            # DejaVu Sans averages ~0.6 em per character; 1 pt = dpi/72 px: fit the label in the tile
            fs = max(4.0, min(9.0, 0.95 * tw / (0.6 * (dpi / 72.0) * max(len(s), 1))))
            y, x = pad + i * ch + th + label_px * 0.5, pad + j * cw + tw * 0.5
            ax.text(x, y, s, color="white", ha="center", va="center", fontsize=fs, family="DejaVu Sans")
    out = Path(out)
    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    plt.close(fig)
    return out


def one_lobe(preset: Preset) -> Preset:
    """``preset`` with its extra scatter lobes (``[scatter2]``, ``[scatter3]``) and its view-depth
    tint (``[depth_tint]``) switched off: the seed's one-lobe look (course notes ch. 2 section 3)
    that the gallery draws beside it."""
    import dataclasses

    from ..io.preset import LOBE_SECTIONS, PARAMS

    extra = set(LOBE_SECTIONS[1:]) | {"depth_tint"}
    vals = dict(preset.values)
    vals.update({p.key: p.off for p in PARAMS if p.section in extra})
    return dataclasses.replace(preset, values=vals, sections=preset.sections - extra)


def gallery_entries(presets: Sequence[Preset]) -> list[tuple[Preset, str]]:
    """The sheet's tiles in order, (preset, label): each preset, and right after a preset with
    extra scatter lobes or a ``[depth_tint]`` its one-lobe look (label "NAME 1 lobe"), so the
    extension's effect reads side by side (issue #13: every extension drawn next to the one-lobe look)."""
    out = []
    for p in presets:
        out.append((p, p.name))
        if one_lobe(p).sections != p.sections:
            out.append((one_lobe(p), f"{p.name} 1 lobe"))
    return out


def gallery(presets: Sequence[Preset | str | Path], out: str | Path, size: int = 160, columns: int | None = None,
            quality: str = "draft") -> Path:
    """Render every preset on the rig (its own shape and size) into a labelled contact sheet PNG;
    a preset with extra scatter lobes is followed by its one-lobe look (:func:`gallery_entries`)."""
    ps = [p if isinstance(p, Preset) else load_preset(p) for p in presets]
    if not ps:
        raise LookdevError("no presets given (and none in materials/)", key="presets")
    if size < 16:
        raise LookdevError("--size must be >= 16", key="--size")
    entries = gallery_entries(ps)
    ncol = columns or int(np.ceil(np.sqrt(len(entries) * 1.5)))
    with Rig(quality) as rig:
        imgs = [rig.render(p, size)[0] for p, _ in entries]
    tiles = [imgs[i:i + ncol] for i in range(0, len(imgs), ncol)]
    labels = [[lb for _, lb in entries[i:i + ncol]] for i in range(0, len(entries), ncol)]
    return contact_sheet(tiles, labels, out)

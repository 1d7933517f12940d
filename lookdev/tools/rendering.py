"""Render API: ``lookdev.render(packet, photo, presets)`` and the ``lookdev render`` command.

Static data (G-buffer, shadow maps, thickness maps, scatter grids) is built once per
(photo, presets' static settings, resolution) and may be kept in an explicit
:class:`RenderCache` that the caller owns (no hidden global state).
"""
from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path

import numpy as np

from .. import __version__
from ..io.errors import LookdevError
from ..io.packet import Packet, load_packet
from ..io.preset import Preset, check_bound_slots, load_preset


@dataclasses.dataclass
class RenderResult:
    """image (H, W, 3) float32 scene-linear Rec.709, premultiplied: colour times coverage, 0 where
    nothing is; coverage (H, W) float32 antialiased fraction of each pixel covered by any geometry
    (food and boards); background (3,) float32 radiance behind it (the photo's dome, 0 without one).
    ``picture()`` is what the camera sees: image + (1 - coverage) * background."""

    image: np.ndarray
    coverage: np.ndarray
    settings: dict
    seconds: float
    background: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3, np.float32))

    def picture(self, background: str = "dome") -> np.ndarray:
        """(H, W, 3) float32 over the photo's environment ("dome") or over nothing ("transparent")."""
        from ..shading.background import behind, check_background, composite

        check_background(background)   # a typo must not silently render "transparent"
        bg = self.background if background == "dome" else np.zeros(3, np.float32)
        return np.asarray(composite(self.image, behind(self.coverage, bg)), np.float32)


class RenderCache:
    """Explicit cache of scenes and static photo data, keyed by what they depend on."""

    def __init__(self):
        self.scenes: dict = {}
        self.statics: dict = {}

    def scene(self, packet: Packet):
        from ..geometry.scene import build_scene

        key = str(packet.root)
        if key not in self.scenes:
            self.scenes[key] = build_scene(packet)
        return self.scenes[key]


def _as_packet(packet) -> Packet:
    return packet if isinstance(packet, Packet) else load_packet(packet)


def load_presets_for(packet: Packet, presets_dir: Path | None, bind: dict[str, Path] | None = None) -> dict[str, Preset]:
    """Bind a preset to every slot: ``bind[slot]`` if given, else ``presets_dir/SLOT.toml``.

    Raises LookdevError naming the slot when a slot has no preset.
    """
    bind = dict(bind or {})
    check_bound_slots(bind, packet)
    out = {}
    for s in packet.slots:
        if s in bind:
            out[s] = load_preset(bind[s])
            continue
        if presets_dir is None:
            raise LookdevError(f"no preset for material slot {s!r}: give --presets DIR with {s}.toml or --bind {s}=FILE",
                               file=packet.file, key="objects.material")
        f = Path(presets_dir) / f"{s}.toml"
        if not f.exists():
            raise LookdevError(f"no preset for material slot {s!r} (expected {f})", file=packet.file, key="objects.material")
        out[s] = load_preset(f)
    return out


def static_key(photo, presets: dict[str, Preset], quality, scale: float) -> tuple:
    """What static data depends on: the photo, the presets' non-fitted settings and the optional
    terms and scatter lobes they switch on (shading.used_terms, used_lobes)."""
    from ..io.preset import PARAMS
    from ..shading.static import used_lobes, used_terms

    stat = tuple(sorted((s, tuple((p.key, p_.values[p.key]) for p in PARAMS if not p.fit), tuple(sorted(p_.primvars.items())),
                         str(p_.deform_path()), tuple(sorted(p_.texts.items())))   # [crumb] deform texture
                        for s, p_ in presets.items()))
    return (photo.name, str(photo.file), stat, str(quality), float(scale), tuple(sorted(used_terms(presets))),
            used_lobes(presets))


def check_scale(photo, scale) -> None:
    """Refuse a resolution scale that is not a finite number > 0 or that asks for a gigantic image."""
    import math

    from ..io.images import MAX_PIXELS

    try:
        ok = not isinstance(scale, bool) and math.isfinite(float(scale)) and float(scale) > 0
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise LookdevError(f"must be a finite number > 0, got {scale!r}", key="--resolution")
    scale = float(scale)
    h, w = round(photo.height * scale), round(photo.width * scale)
    if h < 1 or w < 1 or h * w > MAX_PIXELS:
        raise LookdevError(f"{scale:g} x {photo.width}x{photo.height} gives a {w}x{h} image (limit: 1 to {MAX_PIXELS} pixels)",
                           key="--resolution")


def render(packet, photo: str, presets: dict[str, Preset], *, quality="final", scale: float = 1.0,
           cache: RenderCache | None = None) -> RenderResult:
    """Render one photo of a packet with bound presets.

    Returns RenderResult.image (H, W, 3) float32 scene-linear Rec.709 at the photo's
    resolution times ``scale``, premultiplied (background 0), its coverage and the radiance
    behind it (``RenderResult.picture()`` composites the two).
    """
    from .. import shading
    from ..shading.background import dome_radiance

    t0 = time.perf_counter()
    pk = _as_packet(packet)
    ph = pk.photo(photo) if isinstance(photo, str) else photo
    check_scale(ph, scale)
    cache = cache or RenderCache()
    scene = cache.scene(pk)
    key = (str(pk.root),) + static_key(ph, presets, quality, scale)
    st = cache.statics.get(key)
    if st is None:
        st = shading.build_static(pk, scene, ph, presets, quality, scale)
        cache.statics[key] = st
    params = shading.preset_params(presets, st, pk.units)
    img = np.asarray(shading.shade_jit(params, st), np.float32)
    if not np.all(np.isfinite(img)):
        raise LookdevError("render produced non-finite pixels (please report this packet)", file=pk.file, key=ph.key)
    settings = {"packet": pk.name, "photo": ph.name, "quality": str(quality), "scale": scale,
                "presets": {s: (str(p.file) if p.file else p.name) for s, p in presets.items()},
                "settings": shading.RenderSettings.named(quality).as_dict(), "built": list(st.terms),
                # adaptive supersampling applied (shading.static.adaptive_on) and the points shaded
                "adaptive": st.weight is not None, "shaded_points": shading.real_points(st),
                "lookdev": __version__}
    return RenderResult(img, shading.coverage(st), settings, time.perf_counter() - t0, dome_radiance(ph))


def render_to_files(packet, photo: str, presets_dir: Path | None = None, bind: dict[str, Path] | None = None,
                    exr: Path | None = None, png: Path | None = None, quality="final", scale: float = 1.0,
                    background: str = "dome") -> dict:
    """``lookdev render``: writes a scene-linear RGBA EXR (render settings in its metadata) and optional PNG.

    EXR channels R, G, B, A: A = coverage (any geometry), RGB premultiplied by it, as compositors
    expect. ``background="dome"`` (default, what the camera sees): RGB also holds the photo's dome
    radiance times (1 - A), i.e. the sky is premultiplied emission with alpha 0, and an "over"
    onto a new plate adds it; ``"transparent"``: RGB = 0 where A = 0. The PNG preview is that RGB.
    Metadata ``lookdev:background`` and ``lookdev:background_rgb`` record which.
    """
    from ..io.images import write_exr, write_png
    from ..shading.background import background_for, check_background

    check_background(background)   # before the render, not after it
    pk = _as_packet(packet)
    ph = pk.photo(photo)
    presets = load_presets_for(pk, presets_dir, bind)
    inputs = {Path(p.file).resolve() for p in presets.values() if p.file}
    for out in (exr, png):
        if out is not None and (Path(out).resolve() in inputs or Path(out).resolve() == ph.file.resolve()):
            raise LookdevError("refusing to overwrite an input file", file=out)
    res = render(pk, ph.name, presets, quality=quality, scale=scale)
    bg = background_for(ph, background)
    res.settings.update(background=background, background_rgb=[float(x) for x in bg])
    rgb = res.picture(background)
    out = {}
    if exr is not None:
        meta = {"settings": json.dumps(res.settings), "colorspace": "lin_rec709", "background": background,
                "background_rgb": json.dumps([float(x) for x in bg])}
        out["exr"] = write_exr(exr, rgb, metadata=meta, alpha=res.coverage)
    if png is not None:
        out["png"] = write_png(png, rgb)
    return out

"""Render quality: the static knobs of a photo's data, one set of settings per quality name.

``preview`` (gallery and variant strips: small shadow maps, few dome directions), ``draft``
(what a fit builds by default) and ``final`` (``lookdev render`` and ``report``). The lighting
part is geometry.lights.Quality; ``Quality.final()`` is the same as final's lights here.
"""
from __future__ import annotations

import dataclasses

from ..geometry.lights import Quality
from ..io.errors import LookdevError

QUALITIES = ("preview", "draft", "final")


@dataclasses.dataclass(frozen=True)
class RenderSettings:
    """Static quality knobs. ``ss`` supersampling per axis; ``grid`` scatter grid resolution
    (voxels along the longest axis); ``surface_samples`` whole-surface samples per material
    group; ``gummi_res`` thickness map size (texels per side); ``gummi_layers`` depth-peeled
    layers; ``gummi_blur`` the seed's mapBlur in texels; ``lights`` shadow quality;
    ``adaptive``: shade a pixel that lies on one smooth, evenly lit piece of surface once at its
    centre instead of ss^2 times (odd ss only; shading.static.adaptive_on says when it applies)."""

    ss: int = 3
    grid: int = 64
    surface_samples: int = 6000
    gummi_res: int = 192
    gummi_layers: int = 8
    gummi_blur: float = 1.0
    lights: Quality = dataclasses.field(default_factory=Quality.final)
    adaptive: bool = True

    @classmethod
    def named(cls, name: "str | RenderSettings") -> "RenderSettings":
        """The settings of a quality name (see QUALITIES); a RenderSettings passes through."""
        if isinstance(name, RenderSettings):
            return name
        if name == "preview":
            return cls(ss=2, grid=32, surface_samples=1500, gummi_res=64, gummi_layers=4,
                       lights=Quality(shadow_res=128, area_samples=2, dome_dirs=8, dome_res=48, pcf=3))
        if name == "draft":
            return cls(ss=2, grid=48, surface_samples=3000, gummi_res=128, gummi_layers=6, lights=Quality.draft())
        if name == "final":
            return cls()
        raise LookdevError(f"unknown quality {name!r} (preview | draft | final)", key="quality")

    def as_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["lights"] = dataclasses.asdict(self.lights)
        return d

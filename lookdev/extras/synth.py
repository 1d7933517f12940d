"""Write photo packets from Python: synthetic test scenes and packets rendered by lookdev itself.

Used by the tests (analytic scenes), by parameter-recovery checks (render a packet from a
known preset, then fit it) and by anyone scripting packets. Everything written follows
``photo-packet.md`` exactly, so what this writes any other tool can read.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from ..io.images import write_exr, write_png
from ..io.packet import write_packet_toml


@dataclass
class SynthObject:
    name: str
    mesh: Any                # trimesh.Trimesh
    slot: str          # written as the packet's ``material`` key
    transform: list | None = None


@dataclass
class SynthPhoto:
    name: str
    camera: dict             # position, look_at, up, fov_y_deg
    lights: list[dict]
    image: np.ndarray | None = None   # (H, W, 3) linear; if None a black placeholder of `size`
    size: tuple[int, int] = (32, 32)  # (H, W)
    role: str = "fit"
    mask: np.ndarray | None = None
    exposure: float | None = None
    extras: dict = field(default_factory=dict)
    cards: list[dict] = field(default_factory=list)   # [[photos.cards]]


def write_packet(folder: str | Path, name: str, objects: list[SynthObject], photos: list[SynthPhoto],
                 units: str = "mm", description: str = "", extras: dict | None = None) -> Path:
    """Write ``folder/packet.toml`` with meshes (PLY), photos (float EXR) and masks (PNG)."""
    folder = Path(folder)
    (folder / "geometry").mkdir(parents=True, exist_ok=True)
    (folder / "photos").mkdir(parents=True, exist_ok=True)
    data: dict[str, Any] = {"format": "lookdev-packet/1", "name": name, "description": description, "units": units}
    data.update(extras or {})
    data["objects"] = []
    for o in objects:
        rel = f"geometry/{o.name}.ply"
        o.mesh.export(folder / rel)
        d = {"name": o.name, "mesh": rel, "material": o.slot}
        if o.transform is not None:
            d["transform"] = o.transform
        data["objects"].append(d)
    data["photos"] = []
    for p in photos:
        img = p.image if p.image is not None else np.zeros((*p.size, 3), np.float32)
        rel = f"photos/{p.name}.exr"
        write_exr(folder / rel, img)
        d = {"name": p.name, "file": rel, "colorspace": "lin_rec709", "role": p.role}
        if p.mask is not None:
            mrel = f"photos/{p.name}.mask.png"
            m = np.repeat(np.asarray(p.mask, np.float32)[..., None], 3, -1)
            write_png(folder / mrel, m, encoded=True)
            d["mask"] = mrel
        if p.exposure is not None:
            d["exposure"] = p.exposure
        d.update(p.extras)
        d["camera"] = p.camera
        d["lights"] = list(p.lights)
        if p.cards:
            d["cards"] = list(p.cards)
        data["photos"].append(d)
    write_packet_toml(folder / "packet.toml", data)
    return folder


def sphere_packet(folder: str | Path, name: str = "test-sphere", radius: float = 10.0, size: tuple[int, int] = (32, 32),
                  lights: list[dict] | None = None, subdivisions: int = 3, material: str = "food",
                  camera_distance: float = 60.0, fov: float = 30.0, n_photos: int = 1) -> Path:
    """A unit scene: one icosphere at the origin, camera on +z, a distant key light plus dome."""
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    lights = lights or [{"kind": "distant", "direction": [-0.5, -0.5, -1.0], "color": [1.0, 1.0, 1.0], "intensity": 3.0},
                        {"kind": "dome", "color": [1.0, 1.0, 1.0], "intensity": 0.1}]
    cam = {"position": [0.0, 0.0, camera_distance], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": fov}
    photos = [SynthPhoto(f"photo-{i}", cam, lights, size=size, role="fit" if i < max(1, n_photos - 1) or n_photos == 1 else "holdout")
              for i in range(n_photos)]
    return write_packet(folder, name, [SynthObject("ball", mesh, material)], photos)

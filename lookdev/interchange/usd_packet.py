"""A photo packet skeleton from a USD stage (issue #16 item 4; ``shared/spec/photo-packet.md``).

The stage supplies the geometry, the cameras and the UsdLux lights; the TD supplies the
photos. Each ``UsdGeom.Mesh`` becomes ``geometry/<name>.ply`` (object space, fan-triangulated)
plus an ``[[objects]]`` entry whose ``transform`` is the prim's local-to-world matrix, its
material slot the bound ``UsdShade.Material``'s name (else the mesh's). Each
``UsdGeom.Camera`` becomes one ``[[photos]]`` entry expecting ``photos/<camera>.exr``
(lin_rec709, role fit), lit by every light of the stage.

Lights (UsdLux, https://openusd.org/release/api/usd_lux_page_front.html): emitted
``color * intensity * 2**exposure``; with ``normalize`` the radiance is divided by the
light's world-space area, as UsdLux defines it.

* ``RectLight`` -> ``rect``: emits along its local -Z; ``size`` = width, height scaled.
* ``SphereLight`` -> ``sphere`` (radius scaled); ``treatAsPoint`` -> ``point`` with
  radiant intensity ``L * pi * r**2`` (the sphere's intensity seen from afar).
* ``DistantLight`` -> ``distant``: ``direction`` = its local -Z; UsdLux intensity is the
  illuminance on a perpendicular surface, the packet's irradiance.
* ``DomeLight`` -> ``dome``: uniform radiance; a ``texture:file`` is not carried (warned).
* Other lights (disk, cylinder, geometry, portal) are skipped with a warning.

USD matrices act on row vectors (``p * M``); the packet's ``transform`` is row-major and
acts on column vectors, so it is ``M`` transposed.
"""
from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import tomli_w

from lookdev.io.atomic import atomic_path, atomic_write_text
from lookdev.io.errors import LookdevError, warn
from lookdev.io.packet import FORMAT as PACKET_FORMAT
from lookdev.io.units import UNITS

from . import require


def _name(s: str, taken: set[str]) -> str:
    n = re.sub(r"[^a-z0-9._-]+", "-", s.lower()).strip("-.") or "item"
    base, i = n, 2
    while n in taken:
        n, i = f"{base}-{i}", i + 1
    taken.add(n)
    return n


def _units(mpu: float) -> tuple[str, float]:
    """(packet units, scale from stage units to them)."""
    for u in ("mm", "cm", "m"):
        if math.isclose(mpu, UNITS[u] / 1000.0, rel_tol=1e-9):
            return u, 1.0
    return "m", mpu  # any other metersPerUnit: express everything in metres


def packet_from_usd(stage_file: str | Path, out: str | Path, name: str | None = None,
                    time: float | None = None) -> Path:
    """Write ``out/packet.toml`` and ``out/geometry/*.ply`` from ``stage_file``; returns the toml path."""
    require("pxr")
    from pxr import Gf, Usd, UsdGeom, UsdLux, UsdShade

    stage_file, out = Path(stage_file), Path(out)
    stage = Usd.Stage.Open(str(stage_file)) if stage_file.is_file() else None
    if stage is None:
        raise LookdevError("cannot open as a USD stage", file=stage_file)
    if (out / "packet.toml").resolve() == stage_file.resolve():
        raise LookdevError("refusing to overwrite the input stage", file=stage_file)
    tc = Usd.TimeCode(time) if time is not None else Usd.TimeCode.Default()
    units, s = _units(UsdGeom.GetStageMetersPerUnit(stage))
    xc = UsdGeom.XformCache(tc)

    def world(prim) -> np.ndarray:
        m = np.array(xc.GetLocalToWorldTransform(prim), dtype=np.float64).T  # column-vector form
        return np.diag([s, s, s, 1.0]) @ m

    def point(m, p):
        return [float(x) for x in (m @ np.array([*p, 1.0]))[:3]]

    def axis(m, a):
        v = m[:3, :3] @ np.asarray(a, np.float64)
        return v / np.linalg.norm(v), float(np.linalg.norm(v))

    objects, cameras, lights = [], [], []
    obj_names: set[str] = set()
    meshes: list[tuple[str, np.ndarray, np.ndarray]] = []
    for prim in stage.Traverse():
        img = UsdGeom.Imageable(prim)
        if img and img.ComputeVisibility(tc) == UsdGeom.Tokens.invisible:
            continue
        if prim.IsA(UsdGeom.Mesh):
            mesh = UsdGeom.Mesh(prim)
            pts = np.asarray(mesh.GetPointsAttr().Get(tc) or [], np.float64).reshape(-1, 3)
            counts = list(mesh.GetFaceVertexCountsAttr().Get(tc) or [])
            idx = list(mesh.GetFaceVertexIndicesAttr().Get(tc) or [])
            tris, k = [], 0
            for c in counts:
                tris += [(idx[k], idx[k + j], idx[k + j + 1]) for j in range(1, c - 1)]  # fan
                k += c
            if not tris or not len(pts):
                warn("mesh has no faces; skipped", file=stage_file, key=str(prim.GetPath()))
                continue
            faces = np.asarray(tris, np.int64)
            if mesh.GetOrientationAttr().Get(tc) == UsdGeom.Tokens.leftHanded:
                faces = faces[:, [0, 2, 1]]  # the packet's meshes are right-handed (counter-clockwise)
            oname = _name(prim.GetName(), obj_names)
            mat = UsdShade.MaterialBindingAPI(prim).ComputeBoundMaterial()[0]
            slot = re.sub(r"[^a-z0-9._-]+", "-", (mat.GetPrim().GetName() if mat else prim.GetName()).lower()).strip("-.")
            objects.append({"name": oname, "mesh": f"geometry/{oname}.ply", "material": slot or oname,
                            "transform": [[float(x) for x in r] for r in world(prim)]})
            meshes.append((oname, pts, faces))
        elif prim.IsA(UsdGeom.Camera):
            m = world(prim)
            gc = UsdGeom.Camera(prim).GetCamera(tc)
            fwd, _ = axis(m, (0, 0, -1))  # USD cameras look down their local -Z, +Y up
            up, _ = axis(m, (0, 1, 0))
            pos = point(m, (0, 0, 0))
            reach = gc.focusDistance * s if gc.focusDistance > 0 else 1.0
            cameras.append((prim.GetName(), {
                "position": pos, "look_at": [p + reach * f for p, f in zip(pos, fwd)], "up": [float(x) for x in up],
                "fov_y_deg": float(gc.GetFieldOfView(Gf.Camera.FOVVertical))}))
        elif prim.HasAPI(UsdLux.LightAPI):
            L = _light(prim, UsdLux, tc, world, point, axis, s, stage_file)
            if L is not None:
                lights.append(L)
    if not objects:
        raise LookdevError("the stage has no mesh to become a packet object", file=stage_file)
    if not cameras:
        raise LookdevError("the stage has no camera; a packet photo needs one", file=stage_file)
    if not lights:
        raise LookdevError("the stage has no RectLight, SphereLight, DistantLight or DomeLight", file=stage_file)

    import trimesh

    for oname, pts, faces in meshes:
        with atomic_path(out / "geometry" / f"{oname}.ply") as tmp:
            trimesh.Trimesh(pts, faces, process=False).export(tmp, file_type="ply")
    photo_names: set[str] = set()
    photos = [{"name": (pn := _name(cn, photo_names)), "file": f"photos/{pn}.exr", "colorspace": "lin_rec709",
               "role": "fit", "camera": cam, "lights": lights} for cn, cam in cameras]
    data = {"format": PACKET_FORMAT, "name": name or _name(stage_file.stem, set()),
            "description": f"Skeleton from USD stage {stage_file.name}: supply the photos", "units": units,
            "objects": objects, "photos": photos}
    return atomic_write_text(out / "packet.toml", tomli_w.dumps(data))


def _light(prim, UsdLux, tc, world, point, axis, s, stage_file):
    api = UsdLux.LightAPI(prim)

    def g(attr, default):  # UsdLux schema fallbacks come back from Get(); default only if none
        v = attr.Get(tc) if attr else None
        return default if v is None else v

    intensity = float(g(api.GetIntensityAttr(), 1.0)) * 2.0 ** float(g(api.GetExposureAttr(), 0.0))
    color = [float(x) for x in g(api.GetColorAttr(), (1.0, 1.0, 1.0))]
    normalize = bool(g(api.GetNormalizeAttr(), False))
    if g(api.GetEnableColorTemperatureAttr(), False):
        warn("color temperature is not converted; using color only", file=stage_file, key=str(prim.GetPath()))
    m = world(prim)
    if prim.IsA(UsdLux.RectLight):
        r = UsdLux.RectLight(prim)
        fwd, _ = axis(m, (0, 0, -1))  # UsdLux rect lights emit along local -Z
        up, _ = axis(m, (0, 1, 0))
        w = float(g(r.GetWidthAttr(), 1.0)) * axis(m, (1, 0, 0))[1]
        h = float(g(r.GetHeightAttr(), 1.0)) * axis(m, (0, 1, 0))[1]
        if normalize:
            intensity /= w * h
        pos = point(m, (0, 0, 0))
        return {"kind": "rect", "position": pos, "look_at": [p + max(w, h) * f for p, f in zip(pos, fwd)],
                "up": [float(x) for x in up], "size": [w, h], "color": color, "intensity": intensity}
    if prim.IsA(UsdLux.SphereLight):
        sl = UsdLux.SphereLight(prim)
        rad = float(g(sl.GetRadiusAttr(), 0.5)) * axis(m, (1, 0, 0))[1]
        if normalize:
            intensity /= 4.0 * math.pi * rad * rad
        pos = point(m, (0, 0, 0))
        if g(sl.GetTreatAsPointAttr(), False):
            return {"kind": "point", "position": pos, "color": color, "intensity": intensity * math.pi * rad * rad}
        return {"kind": "sphere", "position": pos, "size": [rad], "color": color, "intensity": intensity}
    if prim.IsA(UsdLux.DistantLight):
        d, _ = axis(m, (0, 0, -1))
        return {"kind": "distant", "direction": [float(x) for x in d], "color": color, "intensity": intensity}
    if prim.IsA(UsdLux.DomeLight):
        tex = UsdLux.DomeLight(prim).GetTextureFileAttr().Get(tc)
        if tex and tex.path:
            warn("dome texture is not carried; a uniform dome of color * intensity is used",
                 file=stage_file, key=str(prim.GetPath()))
        return {"kind": "dome", "color": color, "intensity": intensity}
    warn(f"{prim.GetTypeName()} has no packet light kind; skipped", file=stage_file, key=str(prim.GetPath()))
    return None

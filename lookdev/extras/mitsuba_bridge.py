"""Photo packet -> Mitsuba 3 scene dictionary (optional extra; lookdev never needs it at runtime).

Reads ``packet.toml`` with :mod:`tomllib` directly, so it does not depend on lookdev's own
packet loader. Meshes are loaded from the packet's PLY files with Mitsuba's ``ply`` shape,
so Mitsuba and lookdev see the same triangles.

Mapping of packet lights (photo-packet.md, "Lights") to Mitsuba plugins:

=========  ==========================================================================
rect       ``rectangle`` shape + ``area`` emitter (radiance = color*intensity);
           to_world = look_at(position, look_at, up) @ scale(w/2, h/2, 1).
           Mitsuba rectangles emit along local +z, which look_at points at ``look_at``.
sphere     ``sphere`` shape (center, radius) + ``area`` emitter (radiance).
point      ``point`` emitter, ``intensity`` = radiant intensity (W/sr-like units).
distant    ``directional`` emitter, ``irradiance``, ``direction`` = from light to scene.
dome       ``constant`` emitter, ``radiance``.
=========  ==========================================================================

``[[photos.projectors]]`` become ``projector`` emitters (``projector_to_mitsuba``):
``irradiance`` = a bitmap of color * slide (linear, raw, bilinear, clamped), ``scale`` =
intensity, ``fov`` = fov_y_deg with ``fov_axis`` "y", to_world = look_at(position, look_at, up).
Mitsuba's projector gives pi * scale * texel on the plane z = 1, lookdev.geometry.lights's
projector_irradiance the same; Mitsuba's film and bitmap conventions put image row 0 at the top
and column 0 on the left as seen from behind the projector, as lookdev does (no flip).

Camera: ``perspective``, ``fov_axis='y'``, to_world = look_at(position, look_at, up),
box reconstruction filter (pixel-area integration). The image orientation was checked
empirically (tests/test_references.py::test_bridge_orientation renders an object placed
at +x and finds it in the right half of the picture, and one at +y in the top half):
Mitsuba's look_at frame already gives row 0 = top, +x to the right, so no flip is applied.
"""
from __future__ import annotations

import functools
import os
import sys
import tomllib
from pathlib import Path
from typing import Any

import numpy as np

from lookdev.io.errors import LookdevError

# Variants tried in order when none is set; override with LOOKDEV_MITSUBA_VARIANT.
_PREFERRED_VARIANTS = ("llvm_ad_rgb", "llvm_rgb", "scalar_rgb")
_PROBE_TIMEOUT_S = 300

# A tiny real render: a sphere, one point light, 8x8 pixels, 4 samples. Dr.Jit's LLVM backend
# can pass a trivial ``dr.eval`` and still abort the whole process (SIGABRT in LLVM's code
# generator) on the first real kernel when the system's libLLVM is one it cannot use, so only
# a render in a child process tells whether a variant is safe.
_PROBE_SCRIPT = """
import sys
import numpy as np
import mitsuba as mi
mi.set_variant(sys.argv[1])
T = mi.ScalarTransform4f()
scene = mi.load_dict({
    "type": "scene",
    "integrator": {"type": "path", "max_depth": 2},
    "sensor": {"type": "perspective", "fov": 40.0,
               "to_world": T.look_at(origin=[0, 0, 5], target=[0, 0, 0], up=[0, 1, 0]),
               "film": {"type": "hdrfilm", "width": 8, "height": 8},
               "sampler": {"type": "independent", "sample_count": 4}},
    "ball": {"type": "sphere"},
    "light": {"type": "point", "position": [2.0, 2.0, 3.0],
              "intensity": {"type": "rgb", "value": [10.0, 10.0, 10.0]}},
})
img = np.array(mi.render(scene, spp=4))
assert img.shape[:2] == (8, 8) and np.isfinite(img).all() and img.max() > 0.0, "bad probe image"
print("probe-ok")
"""


def find_libllvm() -> str | None:
    """The newest libLLVM the dynamic linker knows (``ldconfig -p``), or None.

    Debian names them ``libLLVM-15.so.1`` (older) and ``libLLVM.so.19.1`` (package libllvm19);
    the highest major version wins, since Dr.Jit needs a recent one.
    """
    import re
    import subprocess

    for ldconfig in ("ldconfig", "/sbin/ldconfig", "/usr/sbin/ldconfig"):
        try:
            out = subprocess.run([ldconfig, "-p"], capture_output=True, text=True, timeout=30).stdout
            break
        except (OSError, subprocess.SubprocessError):
            continue
    else:
        return None
    found = []
    for line in out.splitlines():
        m = re.match(r"\s*(libLLVM(?:-(\d+)\.so[.\d]*|\.so\.(\d+)[.\d]*))\s.*=>\s*(\S+)", line)
        if m:
            found.append((int(m.group(2) or m.group(3)), m.group(4)))
    return max(found)[1] if found else None


def _with_libllvm(env) -> dict:
    """``env`` with DRJIT_LIBLLVM_PATH set to :func:`find_libllvm`'s library unless already set."""
    if "DRJIT_LIBLLVM_PATH" not in env:
        lib = find_libllvm()
        if lib:
            env["DRJIT_LIBLLVM_PATH"] = lib
    return env


@functools.lru_cache(maxsize=None)
def probe_variant(variant: str) -> tuple[bool, str]:
    """Render a tiny scene with ``variant`` in a child process: ``(ok, why)``.

    ``ok`` is True only when the child exited 0 after a finite, non-black image; ``why`` is the
    tail of its output otherwise (an abort, a missing variant, a timeout). Cached per process.
    """
    import subprocess

    try:
        r = subprocess.run([sys.executable, "-c", _PROBE_SCRIPT, variant], capture_output=True, text=True,
                           env=_with_libllvm(dict(os.environ)), timeout=_PROBE_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return False, f"probe render did not finish in {_PROBE_TIMEOUT_S} s"
    if r.returncode == 0 and "probe-ok" in r.stdout:
        return True, "ok"
    how = f"killed by signal {-r.returncode}" if r.returncode < 0 else f"exit status {r.returncode}"
    tail = " | ".join(ln.strip() for ln in (r.stderr or r.stdout).strip().splitlines()[-3:])
    return False, f"probe render {how}: {tail}"[:400]


@functools.lru_cache(maxsize=None)
def choose_variant(wanted: str | None = None) -> str:
    """The Mitsuba variant this process uses, chosen by :func:`probe_variant`.

    ``wanted`` (else ``LOOKDEV_MITSUBA_VARIANT``) must pass its probe, or this raises a
    LookdevError naming it: a variant someone asked for never switches silently. Without one,
    the first of ``llvm_ad_rgb``, ``llvm_rgb``, ``scalar_rgb`` that the installed Mitsuba has
    and that renders in the probe.
    """
    try:
        import mitsuba as mi
    except ImportError as e:  # optional extra
        raise LookdevError("mitsuba is not installed (pip install mitsuba)") from e
    wanted = wanted or os.environ.get("LOOKDEV_MITSUBA_VARIANT") or None
    if wanted:
        if wanted not in mi.variants():
            raise LookdevError(f"mitsuba has no variant {wanted!r} (has {', '.join(mi.variants())})",
                               key="LOOKDEV_MITSUBA_VARIANT")
        ok, why = probe_variant(wanted)
        if not ok:
            raise LookdevError(f"mitsuba variant {wanted!r} fails its probe render: {why}",
                               key="LOOKDEV_MITSUBA_VARIANT")
        return wanted
    tried = []
    for v in _PREFERRED_VARIANTS:
        if v not in mi.variants():
            continue
        ok, why = probe_variant(v)
        if ok:
            return v
        tried.append(f"{v}: {why}")
    raise LookdevError("no usable mitsuba variant: " + "; ".join(tried))


def _mi(variant: str | None = None):
    """Import mitsuba with the variant :func:`choose_variant` picked; returns the module.

    A variant already set in this process (by :func:`ensure_variant`) is kept when none is asked.
    """
    loaded = sys.modules.get("mitsuba")
    if variant is None and loaded is not None and loaded.variant() is not None:
        return loaded
    variant = choose_variant(variant)
    if variant.startswith("llvm"):
        _with_libllvm(os.environ)   # the same library the probe rendered with
    import mitsuba as mi
    if mi.variant() != variant:
        mi.set_variant(variant)
    return mi


def ensure_variant(variant: str | None = None) -> str:
    """Set the Mitsuba variant (``variant``, else the probed default) and return the active one."""
    return _mi(variant).variant()


def _look_at(mi, position, target, up):
    d = np.asarray(target, np.float64) - np.asarray(position, np.float64)
    u = np.asarray(up, np.float64)
    if np.linalg.norm(np.cross(d, u)) < 1e-6 * np.linalg.norm(d) * max(np.linalg.norm(u), 1e-30):
        # up parallel to the view (a softbox straight overhead): Mitsuba's look_at would give
        # NaN; use the same fallback as lookdev.packet
        dn = d / max(np.linalg.norm(d), 1e-30)
        up = (0.0, 0.0, -1.0) if abs(dn[1]) > 0.9 else (0.0, 1.0, 0.0)
    return mi.ScalarTransform4f().look_at(
        origin=[float(x) for x in position],
        target=[float(x) for x in target],
        up=[float(x) for x in up],
    )


def _rgb(color, intensity) -> dict:
    c = np.asarray(color, dtype=np.float64) * float(intensity)
    return {"type": "rgb", "value": [float(x) for x in c]}


def load_packet_toml(packet_dir: Path) -> dict:
    """Parse ``packet_dir/packet.toml`` (tomllib) and return the raw dictionary."""
    path = Path(packet_dir) / "packet.toml"
    try:
        with open(path, "rb") as f:
            return tomllib.load(f)
    except FileNotFoundError as e:
        raise LookdevError("no packet.toml", file=path) from e
    except tomllib.TOMLDecodeError as e:
        raise LookdevError(f"bad TOML: {e}", file=path) from e


def light_to_mitsuba(light: dict, key: str = "light") -> dict:
    """One packet light table -> a Mitsuba emitter or emitting-shape dictionary."""
    mi = _mi()
    kind = light.get("kind")
    color = light.get("color", [1.0, 1.0, 1.0])
    inten = light.get("intensity", 1.0)
    if kind == "rect":
        w, h = light["size"]
        to_world = _look_at(mi, light["position"], light["look_at"], light.get("up", [0, 1, 0])) @ \
            mi.ScalarTransform4f().scale([w / 2.0, h / 2.0, 1.0])
        return {"type": "rectangle", "to_world": to_world,
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
                "emitter": {"type": "area", "radiance": _rgb(color, inten)}}
    if kind == "sphere":
        return {"type": "sphere", "center": [float(x) for x in light["position"]],
                "radius": float(light["size"][0]),
                "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}},
                "emitter": {"type": "area", "radiance": _rgb(color, inten)}}
    if kind == "point":
        return {"type": "point", "position": [float(x) for x in light["position"]],
                "intensity": _rgb(color, inten)}
    if kind == "distant":
        return {"type": "directional", "direction": [float(x) for x in light["direction"]],
                "irradiance": _rgb(color, inten)}
    if kind == "dome":
        return {"type": "constant", "radiance": _rgb(color, inten)}
    raise LookdevError(f"unknown light kind {kind!r}", key=key)


def projector_to_mitsuba(packet_dir: Path, proj: dict, key: str = "projector") -> dict:
    """One ``[[photos.projectors]]`` table -> a Mitsuba ``projector`` emitter dictionary.

    The slide is read with lookdev's image reader and ``colorspace`` (default lin_rec709), then
    multiplied by ``color`` and handed over as an in-memory linear bitmap (``raw``: no sRGB
    decode), so both renderers see the same texels. The image must lie inside the packet."""
    from lookdev.io.images import read_image, to_lin_rec709, to_rgb
    from lookdev.io.validate import safe_path

    mi = _mi()
    packet_dir = Path(packet_dir)
    path = safe_path(packet_dir, proj.get("image"), packet_dir / "packet.toml", f"{key}.image")
    img = to_lin_rec709(to_rgb(read_image(path, key=f"{key}.image")), proj.get("colorspace", "lin_rec709"))
    tex = np.ascontiguousarray(np.asarray(img, np.float32) * np.asarray(proj.get("color", [1.0, 1.0, 1.0]), np.float32))
    return {"type": "projector",
            "to_world": _look_at(mi, proj["position"], proj["look_at"], proj.get("up", [0, 1, 0])),
            "fov": float(proj["fov_y_deg"]), "fov_axis": "y", "scale": float(proj.get("intensity", 1.0)),
            "irradiance": {"type": "bitmap", "bitmap": mi.Bitmap(tex), "raw": True,
                           "filter_type": "bilinear", "wrap_mode": "clamp"}}


def photo_to_mitsuba_dict(
    packet_dir: Path,
    photo_name: str,
    bsdfs: dict[str, dict] | None = None,
    integrator: dict | None = None,
    spp: int = 64,
    interiors: dict[str, dict] | None = None,
    shape_overrides: dict[str, dict] | None = None,
    with_lights: bool = True,
    rfilter: str = "box",
) -> dict:
    """Build a Mitsuba scene dict for one photo of a packet.

    packet_dir: folder holding packet.toml. photo_name: ``[[photos]].name``.
    bsdfs: slot -> Mitsuba BSDF dict; missing slots get Lambertian grey 0.5.
    integrator: Mitsuba integrator dict (default ``path`` with max_depth 2, i.e. direct light).
    spp: samples per pixel for the ``independent`` sampler.
    interiors: slot -> Mitsuba medium dict placed as the shape's ``interior`` (translucency).
    shape_overrides: slot -> extra keys merged into each shape of that slot.
    with_lights: False leaves the packet's lights out (AOV and mask passes).
    Returns a dict for ``mi.load_dict``; lengths stay in the packet's units.
    """
    mi = _mi()
    packet_dir = Path(packet_dir)
    pk = load_packet_toml(packet_dir)
    photos = {p.get("name"): p for p in pk.get("photos", [])}
    if photo_name not in photos:
        raise LookdevError(f"no photo named {photo_name!r}", file=packet_dir / "packet.toml", key="photos")
    photo = photos[photo_name]
    cam = photo["camera"]
    width, height = _photo_size(packet_dir, photo)

    scene: dict[str, Any] = {"type": "scene"}
    scene["integrator"] = integrator or {"type": "path", "max_depth": 2}
    scene["sensor"] = {
        "type": "perspective",
        "fov_axis": "y",
        "fov": float(cam["fov_y_deg"]),
        "near_clip": float(cam.get("near", 1e-2)),
        "far_clip": float(cam.get("far", 1e5)),
        "to_world": _look_at(mi, cam["position"], cam["look_at"], cam.get("up", [0, 1, 0])),
        "sampler": {"type": "independent", "sample_count": int(spp)},
        "film": {"type": "hdrfilm", "width": int(width), "height": int(height),
                 "pixel_format": "rgb", "component_format": "float32",
                 "rfilter": {"type": rfilter}},
    }
    bsdfs = bsdfs or {}
    interiors = interiors or {}
    shape_overrides = shape_overrides or {}
    for i, obj in enumerate(pk.get("objects", [])):
        mesh = (packet_dir / obj["mesh"]).resolve()
        if not mesh.exists():
            raise LookdevError("mesh file missing", file=mesh, key=f"objects[{i}].mesh")
        slot = obj.get("material", obj["name"])
        shape: dict[str, Any] = {"type": "ply", "filename": str(mesh)}
        if "transform" in obj:
            shape["to_world"] = mi.ScalarTransform4f(np.asarray(obj["transform"], dtype=np.float64).tolist())
        shape["bsdf"] = bsdfs.get(slot, {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.5, 0.5, 0.5]}})
        if slot in interiors:
            shape["interior"] = interiors[slot]
        shape.update(shape_overrides.get(slot, {}))
        scene[f"obj_{i}_{obj['name']}"] = shape
    if with_lights:
        for j, light in enumerate(photo.get("lights", [])):
            scene[f"light_{j}"] = light_to_mitsuba(light, key=f"photos.{photo_name}.lights[{j}]")
        for j, proj in enumerate(photo.get("projectors", [])):
            scene[f"projector_{j}"] = projector_to_mitsuba(packet_dir, proj, key=f"photos.{photo_name}.projectors[{j}]")
    return scene


def _photo_size(packet_dir: Path, photo: dict) -> tuple[int, int]:
    """(width, height) from the photo file if it exists, else from optional width/height keys."""
    if "width" in photo and "height" in photo:
        return int(photo["width"]), int(photo["height"])
    f = packet_dir / photo["file"]
    if f.exists():
        import OpenImageIO as oiio
        inp = oiio.ImageInput.open(str(f))
        if inp is None:
            raise LookdevError("cannot read image", file=f)
        spec = inp.spec()
        inp.close()
        return spec.width, spec.height
    return 160, 160


def render_mitsuba(scene_dict: dict, spp: int, seed: int = 0) -> np.ndarray:
    """Render a scene dict; returns (H, W, 3) float32 linear RGB, row 0 = top.

    Works with any RGB variant (scalar_rgb included); the variant is chosen by ``_mi``.
    """
    mi = _mi()
    scene = mi.load_dict(scene_dict)
    img = mi.render(scene, spp=int(spp), seed=int(seed))
    arr = np.array(img, dtype=np.float32)
    if arr.ndim == 3 and arr.shape[2] > 3:
        arr = arr[:, :, :3]
    return np.ascontiguousarray(arr)


def render_mitsuba_channels(scene_dict: dict, spp: int, seed: int = 0) -> np.ndarray:
    """Like :func:`render_mitsuba` but keeps every film channel (AOV integrators): (H, W, C)."""
    mi = _mi()
    scene = mi.load_dict(scene_dict)
    img = mi.render(scene, spp=int(spp), seed=int(seed))
    return np.ascontiguousarray(np.array(img, dtype=np.float32))

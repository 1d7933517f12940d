"""Rebuild the physically based reference packets (Mitsuba 3 path traces).

    python -m references.build                 # every packet, full quality
    python -m references.build potato-sphere   # some packets
    python -m references.build --quick         # low spp smoke build into a scratch folder
    python -m references.build --list
    python -m references.build --reuse         # re-render only new or changed photos

Each packet is built in ``references/.tmp-<name>-<pid>`` and renamed over
``references/<name>`` only when complete, so a killed build leaves no half packet.
Recipes are the data in RECIPES below; the estimator is documented in references/README.md.
Mitsuba, pyoidn and colour-science are needed here only (optional extra of lookdev).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent
sys.path.insert(0, str(ROOT.parent))

from lookdev.extras import mitsuba_bridge as mb  # noqa: E402

# ---------------------------------------------------------------------------------------
# Measured media, mm^-1, isotropic phase (so sigma_s = sigma_s').  Values copied from the
# SubsurfaceParameterTable in pbrt-v4 src/pbrt/media.cpp (mmp/pbrt-v4, commit 0205b861),
# which tabulates Jensen et al. 2001 ("A Practical Model for Subsurface Light Transport")
# and Narasimhan et al. 2006 ("Acquiring Scattering Properties of Participating Media by
# Dilution").
# ---------------------------------------------------------------------------------------
PBRT_SOURCE = "pbrt-v4 src/pbrt/media.cpp SubsurfaceParameterTable (github.com/mmp/pbrt-v4 @ 0205b8619b0f)"
MEDIA = {
    "Apple": ((2.29, 2.39, 1.97), (0.0030, 0.0034, 0.046), "Jensen et al. 2001"),
    "Chicken1": ((0.15, 0.21, 0.38), (0.015, 0.077, 0.19), "Jensen et al. 2001"),
    "Chicken2": ((0.19, 0.25, 0.32), (0.018, 0.088, 0.20), "Jensen et al. 2001"),
    "Cream": ((7.38, 5.47, 3.15), (0.0002, 0.0028, 0.0163), "Jensen et al. 2001"),
    "Ketchup": ((0.18, 0.07, 0.03), (0.061, 0.97, 1.45), "Jensen et al. 2001"),
    "Potato": ((0.68, 0.70, 0.55), (0.0024, 0.0090, 0.12), "Jensen et al. 2001"),
    "Wholemilk": ((2.55, 3.21, 3.77), (0.0011, 0.0024, 0.014), "Jensen et al. 2001"),
    "Regular Chocolate Milk": ((1.4585, 2.1289, 2.9527), (0.010063, 0.043125, 0.14375),
                               "Narasimhan et al. 2006"),
    # milk-like media for issue 13 (diffusion length as large as a small object)
    "Lowfat Chocolate Milk": ((0.64925, 0.83916, 1.1057), (0.0115, 0.0368, 0.1564), "Narasimhan et al. 2006"),
    "Regular Soy Milk": ((0.59223, 0.73866, 1.4693), (0.0019167, 0.0095833, 0.065167),
                         "Narasimhan et al. 2006"),
}


def sigma_tr(name):
    """Effective transport coefficient sigma_tr = sqrt(3 sigma_a (sigma_a + sigma_s')) per channel
    (RGB, mm^-1; diffusion theory, Jensen et al. 2001 eq. 7); 1/sigma_tr is the diffusion length."""
    sp, sa, _ = MEDIA[name]
    sp, sa = np.asarray(sp, float), np.asarray(sa, float)
    return np.sqrt(3.0 * sa * (sa + sp))

SURFACE_IOR = 1.3
NOISE_TARGET = 0.5


# ---------------------------------------------------------------------------------------
# Geometry (mm).  Closed meshes for food; the board is an open grid.
# ---------------------------------------------------------------------------------------
def _trimesh():
    import trimesh
    return trimesh


def sphere_mesh(radius, subdiv=4, scale=(1.0, 1.0, 1.0), center=(0.0, 0.0, 0.0)):
    tm = _trimesh()
    m = tm.creation.icosphere(subdivisions=subdiv, radius=radius)
    m.apply_scale(np.asarray(scale, dtype=np.float64))
    m.apply_translation(np.asarray(center, dtype=np.float64))
    return m


def sdf_mesh(sdf, lo, hi, voxel):
    """Watertight mesh of the zero set of ``sdf(points (N,3)) -> (N,)`` by marching cubes."""
    tm = _trimesh()
    from skimage.measure import marching_cubes
    # the odd offset keeps grid samples off flat faces (no zero-area triangles)
    lo = np.asarray(lo, float) - 2.137 * voxel
    hi = np.asarray(hi, float) + 2 * voxel
    n = np.ceil((hi - lo) / voxel).astype(int) + 1
    axes = [lo[i] + voxel * np.arange(n[i]) for i in range(3)]
    g = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    vol = sdf(g).reshape(n)
    verts, faces, _, _ = marching_cubes(vol, 0.0, spacing=(voxel,) * 3)
    # process=False: trimesh's tolerance merge would pinch tiny faces into non-manifold edges
    m = tm.Trimesh(verts + lo, faces, process=False)
    tm.repair.fix_normals(m)
    if m.volume < 0:
        m.invert()
    assert m.is_watertight, "sdf mesh not watertight"
    return m


def rounded_box_sdf(half, r):
    half = np.asarray(half, float) - r

    def f(p):
        q = np.abs(p) - half
        return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0) - r
    return f


def slab_mesh(size, r=2.0, voxel=0.7):
    half = np.asarray(size, float) / 2
    return sdf_mesh(rounded_box_sdf(half, r), -half, half, voxel)


def wedge_mesh(size, r=1.5, voxel=0.7):
    """A wedge (like a cut apple or cheese wedge): rounded box cut by a slanted plane."""
    half = np.asarray(size, float) / 2
    box = rounded_box_sdf(half, r)
    nrm = np.array([0.0, 1.0, 0.0]) * half[2] + np.array([0.0, 0.0, 1.0]) * half[1] * 0.9
    nrm = nrm / np.linalg.norm(nrm)

    def f(p):
        return np.maximum(box(p), p @ nrm)
    return sdf_mesh(f, -half, half, voxel)


def cylinder_mesh(radius, height, r=2.0, voxel=0.7, taper=0.0):
    """Rounded (optionally tapered, like a panna cotta) cylinder along y, base at y=-h/2."""
    def f(p):
        y = p[:, 1]
        rad = radius - taper * (y + height / 2) / height
        d_rad = np.hypot(p[:, 0], p[:, 2]) - (rad - r)
        d_y = np.abs(y) - (height / 2 - r)
        q = np.stack([d_rad, d_y], -1)
        return np.linalg.norm(np.maximum(q, 0), axis=-1) + np.minimum(q.max(-1), 0) - r
    return sdf_mesh(f, [-radius, -height / 2, -radius], [radius, height / 2, radius], voxel)


def board_mesh(size, y, n=4):
    """Open, upward-facing grid quad at height y (the floor / cutting board)."""
    tm = _trimesh()
    s = np.linspace(-size / 2, size / 2, n + 1)
    xx, zz = np.meshgrid(s, s, indexing="ij")
    v = np.stack([xx.ravel(), np.full(xx.size, y), zz.ravel()], -1)
    f = []
    for i in range(n):
        for j in range(n):
            a = i * (n + 1) + j
            b, c, d = a + 1, a + n + 1, a + n + 2
            f += [[a, b, d], [a, d, c]]
    m = tm.Trimesh(v, np.asarray(f), process=False)
    if m.face_normals[:, 1].mean() < 0:
        m.invert()
    return m


def make_geometry(spec):
    kind = spec["shape"]
    if kind == "sphere":
        return sphere_mesh(spec["radius"], spec.get("subdiv", 4), spec.get("scale", (1, 1, 1)),
                           spec.get("center", (0, 0, 0)))
    if kind == "slab":
        m = slab_mesh(spec["size"], spec.get("round", 2.0))
    elif kind == "wedge":
        m = wedge_mesh(spec["size"], spec.get("round", 1.5))
    elif kind == "cylinder":
        m = cylinder_mesh(spec["radius"], spec["height"], spec.get("round", 2.0), taper=spec.get("taper", 0.0))
    elif kind == "board":
        return board_mesh(spec["size"], spec["y"])
    else:
        raise ValueError(kind)
    m.apply_translation(np.asarray(spec.get("center", (0, 0, 0)), float))
    return m


# ---------------------------------------------------------------------------------------
# Lights and cameras (packet dictionaries).  Intensities in recipes are relative: each photo
# is auto-exposed by scaling all its lights by one factor (rounded) so the food's masked
# mean reads about EXPOSE_TARGET; the final intensities are what packet.toml records.
# ---------------------------------------------------------------------------------------
EXPOSE_TARGET = 0.25
EXPOSE_TARGET_BACKLIT = 0.15


def rect(pos, size=(40, 40), at=(0, 0, 0), up=(0, 1, 0), color=(1, 1, 1), i=20.0):
    return {"kind": "rect", "position": _f(pos), "look_at": _f(at), "up": _f(up),
            "size": _f(size), "color": _f(color), "intensity": float(i)}


def sph(pos, radius=6.0, color=(1, 1, 1), i=40.0):
    return {"kind": "sphere", "position": _f(pos), "size": [float(radius)], "color": _f(color), "intensity": float(i)}


def point(pos, color=(1, 1, 1), i=1e4):
    return {"kind": "point", "position": _f(pos), "color": _f(color), "intensity": float(i)}


def distant(direction, color=(1, 1, 1), i=2.0):
    return {"kind": "distant", "direction": _f(direction), "color": _f(color), "intensity": float(i)}


def dome(i=0.08, color=(1, 1, 1)):
    return {"kind": "dome", "color": _f(color), "intensity": float(i)}


def _f(v):
    return [float(x) for x in v]


def cam(pos, at=(0, 0, 0), fov=25.0, up=(0, 1, 0)):
    return {"position": _f(pos), "look_at": _f(at), "up": _f(up), "fov_y_deg": float(fov)}


WARM = (1.0, 0.92, 0.8)
COOL = (0.8, 0.9, 1.0)

# Translucent slot: medium name + roughness (GGX alpha of the wet reflection) + display colour
# (used only as the denoiser's albedo guide).
RECIPES = [
    {
        "name": "potato-sphere",
        "description": "Peeled potato ball (Potato, r=15 mm), floating; softbox key and softbox backlight fit, softbox key and sphere-light rim holdouts",
        "objects": [{"name": "potato", "slot": "potato", "geo": {"shape": "sphere", "radius": 15.0}}],
        "slots": {"potato": {"medium": "Potato", "roughness": 0.25}},
        "photos": [
            {"name": "key-left", "role": "fit", "camera": cam((0, 20, 120)),
             "lights": [rect((-70, 60, 60), (40, 40), color=WARM, i=20), dome(0.06)]},
            {"name": "key-right", "role": "holdout", "camera": cam((30, 10, 115)),
             "lights": [rect((80, 30, 40), (30, 50), i=20), dome(0.06, COOL)]},
            {"name": "backlit", "role": "fit", "backlit": True, "camera": cam((0, 10, 120)),
             "lights": [rect((10, 40, -90), (40, 40), i=20), dome(0.04)]},
            {"name": "rim-left", "role": "holdout", "backlit": True, "camera": cam((-20, 15, 120)),
             "lights": [sph((-55, 30, -70), 8.0, WARM, i=40), dome(0.04, COOL)]},
        ],
    },
    {
        "name": "chicken-slab",
        "description": "Raw chicken breast slab 36x10x26 mm (Chicken1); side softboxes and a rim backlight fit, top softbox holdout",
        "objects": [{"name": "chicken", "slot": "chicken",
                     "geo": {"shape": "slab", "size": (36.0, 10.0, 26.0), "round": 2.5}}],
        "slots": {"chicken": {"medium": "Chicken1", "roughness": 0.2}},
        "photos": [
            {"name": "top-key", "role": "holdout", "camera": cam((0, 60, 100)),
             "lights": [rect((-40, 90, 30), (50, 50), i=15), dome(0.05)]},
            {"name": "side-key", "role": "fit", "camera": cam((-50, 40, 100)),
             "lights": [rect((90, 40, 20), (40, 40), color=WARM, i=15), rect((-60, 50, 70), (30, 30), i=5)]},
            {"name": "rim-back", "role": "fit", "backlit": True, "camera": cam((0, 40, 110)),
             "lights": [rect((0, 30, -90), (60, 30), i=15), dome(0.03)]},
        ],
    },
    {
        "name": "apple-wedge",
        "description": "Apple wedge 40x24x28 mm (Apple); sphere light key and distant backlight fit, point key holdout",
        "objects": [{"name": "apple", "slot": "apple",
                     "geo": {"shape": "wedge", "size": (40.0, 24.0, 28.0), "round": 1.5}}],
        "slots": {"apple": {"medium": "Apple", "roughness": 0.12}},
        "photos": [
            {"name": "sphere-key", "role": "fit", "camera": cam((20, 50, 110)),
             "lights": [sph((-50, 70, 50), 8.0, i=40), dome(0.06)]},
            {"name": "point-key", "role": "holdout", "camera": cam((-30, 40, 110)),
             "lights": [point((60, 80, 60), WARM, i=1e4), dome(0.05, COOL)]},
            {"name": "sun-back", "role": "fit", "backlit": True, "camera": cam((10, 30, 115)),
             "lights": [distant((0.1, -0.45, 1.0), i=2.0), dome(0.05)]},
        ],
    },
    {
        "name": "ketchup-dollop",
        "description": "Ketchup dollop (Ketchup, flattened ellipsoid 32x12x28 mm) on a grey board; softbox and sphere backlight fit, sun holdout",
        "objects": [
            {"name": "ketchup", "slot": "ketchup",
             "geo": {"shape": "sphere", "radius": 1.0, "scale": (16.0, 6.0, 14.0), "center": (0, 6.05, 0)}},
            {"name": "board", "slot": "board", "geo": {"shape": "board", "size": 400.0, "y": 0.0}},
        ],
        "slots": {"ketchup": {"medium": "Ketchup", "roughness": 0.08},
                  "board": {"board": True, "reflectance": (0.4, 0.4, 0.4)}},
        "photos": [
            {"name": "softbox", "role": "fit", "camera": cam((0, 70, 90), (0, 4, 0)),
             "lights": [rect((-50, 80, 40), (50, 50), i=15), dome(0.05)]},
            {"name": "sun", "role": "holdout", "camera": cam((40, 50, 90), (0, 4, 0)),
             "lights": [distant((-0.6, -1.0, -0.3), WARM, i=2.0), dome(0.05, COOL)]},
            {"name": "backlit", "role": "fit", "backlit": True, "camera": cam((0, 50, 100), (0, 4, 0)),
             "lights": [sph((0, 25, -60), 8.0, i=40), dome(0.03)]},
        ],
    },
    {
        "name": "chicken-cluster",
        "description": "Cluster of five chicken pieces (Chicken2 ellipsoids 8-13 mm); softbox and sun backlight fit, sphere light holdout",
        "objects": [
            {"name": f"piece{k}", "slot": "chicken",
             "geo": {"shape": "sphere", "radius": 1.0, "subdiv": 3, "scale": s, "center": c}}
            for k, (s, c) in enumerate([
                ((12.0, 9.0, 10.0), (-12.0, 0.0, 0.0)),
                ((10.0, 8.0, 9.0), (10.5, -1.0, 2.0)),
                ((8.0, 7.0, 8.0), (0.0, -1.5, -14.0)),
                ((9.0, 7.5, 8.5), (-1.0, 1.0, 13.5)),
                ((7.0, 6.0, 7.0), (1.0, 12.5, 0.0)),
            ])
        ],
        "slots": {"chicken": {"medium": "Chicken2", "roughness": 0.2}},
        "photos": [
            {"name": "softbox", "role": "fit", "camera": cam((0, 60, 110), fov=28),
             "lights": [rect((-60, 70, 50), (50, 50), i=15), dome(0.05)]},
            {"name": "sphere-side", "role": "holdout", "camera": cam((-40, 40, 110), fov=28),
             "lights": [sph((70, 30, 30), 8.0, WARM, i=40), dome(0.06, COOL)]},
            {"name": "backlit", "role": "fit", "backlit": True, "camera": cam((0, 40, 115), fov=28),
             "lights": [distant((-0.2, -0.4, 1.0), i=2.0), rect((0, 80, 0), (40, 40), i=3), dome(0.05)]},
        ],
    },
    {
        "name": "chicken-ketchup",
        "description": "Two slots: chicken slab 36x10x26 mm (Chicken1) with a ketchup dollop 16x6x14 mm (Ketchup) on top; side softbox and rim backlight fit, top softbox holdout",
        "objects": [
            {"name": "chicken", "slot": "chicken",
             "geo": {"shape": "slab", "size": (36.0, 10.0, 26.0), "round": 2.5}},
            {"name": "ketchup", "slot": "ketchup",
             "geo": {"shape": "sphere", "radius": 1.0, "scale": (8.0, 3.0, 7.0), "center": (3.0, 8.1, 1.0)}},
        ],
        "slots": {"chicken": {"medium": "Chicken1", "roughness": 0.2},
                  "ketchup": {"medium": "Ketchup", "roughness": 0.08}},
        "photos": [
            {"name": "top-key", "role": "holdout", "camera": cam((0, 60, 100), (0, 3, 0)),
             "lights": [rect((-40, 90, 30), (50, 50), i=15), dome(0.05)]},
            {"name": "side-key", "role": "fit", "camera": cam((50, 40, 100), (0, 3, 0)),
             "lights": [rect((-90, 40, 20), (40, 40), color=WARM, i=15), dome(0.04, COOL)]},
            {"name": "rim-back", "role": "fit", "backlit": True, "camera": cam((0, 40, 110), (0, 3, 0)),
             "lights": [rect((0, 30, -90), (60, 30), i=15), dome(0.03)]},
        ],
    },
    {
        "name": "choco-pannacotta",
        "description": "Chocolate panna cotta (Regular Chocolate Milk, tapered cylinder r=16 mm h=22 mm), top softbox; sphere-light backlit holdout",
        "objects": [{"name": "pannacotta", "slot": "pannacotta",
                     "geo": {"shape": "cylinder", "radius": 16.0, "height": 22.0, "round": 3.0, "taper": 3.0}}],
        "slots": {"pannacotta": {"medium": "Regular Chocolate Milk", "roughness": 0.1}},
        "photos": [
            {"name": "top-softbox", "role": "fit", "camera": cam((0, 40, 110)),
             "lights": [rect((-20, 100, 20), (60, 60), i=10), dome(0.05)]},
            {"name": "side-sphere", "role": "fit", "camera": cam((40, 30, 110)),
             "lights": [sph((-70, 20, 40), 8.0, WARM, i=40), dome(0.05, COOL)]},
            {"name": "backlit", "role": "holdout", "backlit": True, "camera": cam((0, 20, 120)),
             "lights": [sph((-10, 10, -70), 10.0, i=40), dome(0.03)]},
        ],
    },
    # Issue 13: milk-like media whose diffusion length 1/sigma_tr is as large as the object.
    # The objects are small (12 and 10 mm) so a path's random walk stays affordable (the
    # README: Cream / Wholemilk in few-cm objects never converged); cameras move in to ~50 mm.
    {
        "name": "chocmilk-pudding",
        "description": "Small chocolate milk pudding (Lowfat Chocolate Milk, tapered cylinder r=4.5 mm h=6 mm, diffusion length red 6.6 mm, blue 1.3 mm), floating; top softbox and rect backlight fit, sphere-light backlit holdout",
        "objects": [{"name": "pudding", "slot": "pudding",
                     "geo": {"shape": "cylinder", "radius": 4.5, "height": 6.0, "round": 1.2, "taper": 0.8}}],
        "slots": {"pudding": {"medium": "Lowfat Chocolate Milk", "roughness": 0.1}},
        "photos": [
            {"name": "top-softbox", "role": "fit", "camera": cam((0, 13.5, 34.5)),
             "lights": [rect((-11, 34, 11), (15, 15), i=10), dome(0.05)]},
            {"name": "backlit", "role": "fit", "backlit": True, "camera": cam((0, 13.5, 34.5)),
             "lights": [rect((0, 16.5, -30), (15, 11), i=10), dome(0.03)]},
            {"name": "rim-left", "role": "holdout", "backlit": True, "camera": cam((-7.5, 10.5, 35)),
             "lights": [sph((-19, 7.5, -26), 4.0, WARM, i=40), dome(0.04, COOL)]},
        ],
    },
    {
        "name": "soymilk-jelly",
        "description": "Soy milk jelly cube (Regular Soy Milk, rounded cube 10 mm, diffusion length red 17 mm, blue 1.8 mm), floating; softbox and distant backlight fit, side-back sphere-light holdout",
        "objects": [{"name": "jelly", "slot": "jelly",
                     "geo": {"shape": "slab", "size": (10.0, 10.0, 10.0), "round": 1.5}}],
        "slots": {"jelly": {"medium": "Regular Soy Milk", "roughness": 0.08}},
        "photos": [
            {"name": "softbox", "role": "fit", "camera": cam((20, 22, 40)),
             "lights": [rect((-25, 40, 25), (20, 20), i=10), dome(0.05)]},
            {"name": "sun-back", "role": "fit", "backlit": True, "camera": cam((20, 22, 40)),
             "lights": [distant((0.2, -0.5, 1.0), i=2.0), dome(0.04)]},
            # side-back light (102 deg from the camera): not backlit by the test's 107 deg rule
            {"name": "rim-left", "role": "holdout", "camera": cam((-15, 20, 45)),
             "lights": [sph((-30, 20, -30), 4.0, WARM, i=40), dome(0.04, COOL)]},
        ],
    },
    {
        "name": "opaque-validation",
        "opaque": True,
        "description": "Renderer validation: Lambertian and glossy objects on a grey board, direct light only",
        "objects": [
            {"name": "matte-ball", "slot": "matte", "geo": {"shape": "sphere", "radius": 10.0, "center": (-14, 10, 0)}},
            {"name": "glossy-ball", "slot": "glossy", "geo": {"shape": "sphere", "radius": 10.0, "center": (14, 10, 0)}},
            {"name": "matte-block", "slot": "matte", "geo": {"shape": "slab", "size": (14.0, 14.0, 14.0),
                                                             "round": 1.0, "center": (0, 7.02, -20)}},
            {"name": "board", "slot": "board", "geo": {"shape": "board", "size": 400.0, "y": 0.0}},
        ],
        "slots": {"matte": {"diffuse": (0.7, 0.5, 0.3)},
                  "glossy": {"diffuse": (0.2, 0.35, 0.6), "roughness": 0.15, "ior": 1.5},
                  "board": {"board": True, "reflectance": (0.4, 0.4, 0.4)}},
        "photos": [
            {"name": "rect-key", "role": "fit", "camera": cam((0, 60, 110), (0, 6, -4), fov=30),
             "lights": [rect((-50, 80, 50), (40, 40), i=15), dome(0.05)]},
            {"name": "point-key", "role": "fit", "camera": cam((30, 50, 110), (0, 6, -4), fov=30),
             "lights": [point((50, 90, 50), i=1e4)]},
            {"name": "sphere-key", "role": "fit", "camera": cam((-30, 50, 110), (0, 6, -4), fov=30),
             "lights": [sph((60, 50, 40), 8.0, WARM, i=40), dome(0.03, COOL)]},
            {"name": "sun-back", "role": "holdout", "backlit": True, "camera": cam((0, 50, 115), (0, 6, -4), fov=30),
             "lights": [distant((0.3, -0.6, 1.0), i=2.0), dome(0.05)]},
        ],
    },
]


# ---------------------------------------------------------------------------------------
# Rendering
# ---------------------------------------------------------------------------------------
class Quality:
    def __init__(self, quick=False, spp_scale=1.0):
        s = 0.05 if quick else spp_scale
        # base spp per half and per round; rounds add 1, 1, 2, 4, 8, 16 x base (cap 32 x base)
        self.med_spp = max(8, int(round(128 * s / 8)) * 8)    # volumetric pass
        self.opaque_spp = max(8, int(round(64 * s / 8)) * 8)   # direct-only scenes
        self.refl_spp = max(8, int(round(32 * s / 8)) * 8)    # reflection pass
        self.rounds = (1,) if quick else (1, 1, 2, 4, 8, 16)
        self.noise_stop = 0.45
        self.photo_seconds = 200.0   # no round starts that would end after this (noise then recorded as is)
        self.aux_spp = 16 if quick else 64
        self.expose_spp = 8 if quick else 16
        self.max_depth = 1024


def slot_coeffs(slot):
    """(sigma_s', sigma_a) of a translucent recipe slot, mm^-1 RGB: the slot's own ``coeffs``
    (fitted media, benchmarks/fit_vs_mitsuba.py) when given, else its measured ``medium``."""
    if "coeffs" in slot:
        return tuple(slot["coeffs"])
    sp, sa, _ = MEDIA[slot["medium"]]
    return sp, sa


def medium_dict(name):
    sp, sa = slot_coeffs(name if isinstance(name, dict) else {"medium": name})
    sp, sa = np.asarray(sp), np.asarray(sa)
    st = sp + sa
    return {"type": "homogeneous",
            # Mitsuba's RGB textures must lie in [0, 1]: normalised colour times a scale
            "sigma_t": {"type": "rgb", "value": (st / st.max()).tolist()},
            "albedo": {"type": "rgb", "value": (sp / st).tolist()},
            "scale": float(st.max()), "sample_emitters": True,
            "phase": {"type": "isotropic"}}


def display_albedo(name):
    """Diffuse-equivalent colour of a medium (a MEDIA name or a recipe slot; guide image for the
    denoiser only)."""
    sp, sa = slot_coeffs(name if isinstance(name, dict) else {"medium": name})
    a = np.asarray(sp) / (np.asarray(sp) + np.asarray(sa))
    # diffusion-theory total diffuse reflectance ~ a'/(1+sqrt(3(1-a')))^2-ish, clipped.
    return np.clip(a / (1 + 2.5 * np.sqrt(3 * (1 - a))) ** 2 * 1.5, 0.02, 0.95).tolist()


def _black():
    return {"type": "diffuse", "reflectance": {"type": "rgb", "value": [0.0, 0.0, 0.0]}}


def _diffuse(c):
    return {"type": "diffuse", "reflectance": {"type": "rgb", "value": [float(x) for x in c]}}


def _roughplastic(alpha, ior, diffuse=(0, 0, 0)):
    return {"type": "roughplastic", "distribution": "ggx", "alpha": float(alpha),
            "int_ior": float(ior), "ext_ior": 1.0, "nonlinear": False,
            "diffuse_reflectance": {"type": "rgb", "value": [float(x) for x in diffuse]}}


def food_slots(recipe):
    return [s for s, v in recipe["slots"].items() if not v.get("board")]


def passes_for(recipe):
    """Return list of (label, bsdfs, interiors, integrator, kind) render passes summed per photo."""
    slots = recipe["slots"]
    boards = {s: _diffuse(v["reflectance"]) for s, v in slots.items() if v.get("board")}
    if recipe.get("opaque"):
        bs = dict(boards)
        for s in food_slots(recipe):
            v = slots[s]
            bs[s] = _roughplastic(v["roughness"], v["ior"], v["diffuse"]) if "roughness" in v else _diffuse(v["diffuse"])
        return [("direct", bs, {}, {"type": "path", "max_depth": 2}, "opaque")]
    med_bs = dict(boards)
    interiors = {}
    for s in food_slots(recipe):
        med_bs[s] = {"type": "null"}
        interiors[s] = medium_dict(slots[s])
    refl_bs = {s: _black() for s in boards}
    for s in food_slots(recipe):
        refl_bs[s] = _roughplastic(slots[s]["roughness"], SURFACE_IOR)
    return [
        ("medium", med_bs, interiors, {"type": "volpathmis", "max_depth": 1024, "rr_depth": 1024}, "medium"),
        ("reflection", refl_bs, {}, {"type": "path", "max_depth": 2}, "refl"),
    ]


def aux_images(pdir, photo, recipe, spp):
    """(coverage (H,W), albedo (H,W,3), normal (H,W,3)) from noise-free-ish AOV passes."""
    slots = recipe["slots"]
    aov = {"type": "aov", "aovs": "alb:albedo,nn:sh_normal"}
    bs = {}
    for s, v in slots.items():
        if v.get("board"):
            bs[s] = _diffuse(v["reflectance"])
        elif "medium" in v or "coeffs" in v:
            bs[s] = _diffuse(display_albedo(v))
        else:
            bs[s] = _diffuse(v["diffuse"])
    d = mb.photo_to_mitsuba_dict(pdir, photo, bsdfs=bs, integrator=aov, spp=spp, with_lights=False)
    img = mb.render_mitsuba_channels(d, spp, seed=7)
    albedo, normal = img[..., 0:3], img[..., 3:6]
    # coverage: food white, everything else black
    cov_bs = {s: (_black() if v.get("board") else _diffuse((1, 1, 1))) for s, v in slots.items()}
    d = mb.photo_to_mitsuba_dict(pdir, photo, bsdfs=cov_bs, integrator={"type": "aov", "aovs": "alb:albedo"},
                                 spp=spp, with_lights=False)
    cov = mb.render_mitsuba_channels(d, spp, seed=8)[..., 0]
    return cov, np.clip(albedo, 0, 1).astype(np.float32), np.clip(normal, -1, 1).astype(np.float32)


NAN_PIXELS = [0]


def render_passes(pdir, photo_name, recipe, q, seed, scale_spp=1.0, crop=None):
    """Sum of the photo's passes; crop = (x0, y0, w, h) renders only that window."""
    total = None
    for label, bs, inter, integ, kind in passes_for(recipe):
        spp = {"medium": q.med_spp, "refl": q.refl_spp, "opaque": q.opaque_spp}[kind]
        spp = max(4, int(spp * scale_spp))
        d = mb.photo_to_mitsuba_dict(pdir, photo_name, bsdfs=bs, interiors=inter, integrator=integ, spp=spp)
        if crop is not None:
            d["sensor"]["film"].update({"crop_offset_x": int(crop[0]), "crop_offset_y": int(crop[1]),
                                        "crop_width": int(crop[2]), "crop_height": int(crop[3])})
        img = mb.render_mitsuba(d, spp, seed=seed * 7919 + {"medium": 0, "reflection": 101, "direct": 202}[label])
        bad = ~np.isfinite(img).all(-1)
        if bad.any():  # rare invalid path samples poison a pixel; count them, treat as black
            NAN_PIXELS[0] += int(bad.sum())
            img = np.where(bad[..., None], 0.0, img).astype(np.float32)
        total = img if total is None else total + img
    return total


def crop_box(mask_any, margin=10):
    """(x0, y0, w, h) around the food plus a margin (denoiser context), inside the frame."""
    ys, xs = np.nonzero(mask_any)
    H, W = mask_any.shape
    x0, x1 = max(0, xs.min() - margin), min(W, xs.max() + 1 + margin)
    y0, y1 = max(0, ys.min() - margin), min(H, ys.max() + 1 + margin)
    return int(x0), int(y0), int(x1 - x0), int(y1 - y0)


def denoise(img, albedo, normal):
    import pyoidn
    return pyoidn.denoise(np.ascontiguousarray(img, np.float32), np.ascontiguousarray(albedo),
                          np.ascontiguousarray(normal), hdr=True, clean_aux=True, quality="high")


def noise_figure(a, b, mask):
    """Mean CIEDE2000 between two linear Rec.709 images inside mask (lookdev.tools.metrics)."""
    from lookdev.tools.metrics import delta_e2000
    return float(delta_e2000(a, b)[mask].mean())


def write_exr(path, img):
    import OpenImageIO as oiio
    img = np.ascontiguousarray(img, np.float32)
    spec = oiio.ImageSpec(img.shape[1], img.shape[0], 3, oiio.HALF)
    spec.attribute("compression", "zip")
    spec.attribute("oiio:ColorSpace", "lin_rec709")
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), spec)
    out.write_image(img)
    out.close()


def write_mask(path, mask):
    import OpenImageIO as oiio
    m = np.ascontiguousarray((mask.astype(np.uint8) * 255)[..., None])
    spec = oiio.ImageSpec(m.shape[1], m.shape[0], 1, oiio.UINT8)
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), spec)
    out.write_image(m)
    out.close()


def _round_sig(x, n=3):
    if x == 0:
        return 0.0
    return float(round(x, -int(math.floor(math.log10(abs(x)))) + (n - 1)))


def packet_dict(recipe, photos_lights, size):
    objs = []
    for o in recipe["objects"]:
        objs.append({"name": o["name"], "mesh": f"geometry/{o['name']}.ply", "material": o["slot"]})
    photos = []
    for p in recipe["photos"]:
        photos.append({
            "name": p["name"], "file": f"photos/{p['name']}.exr", "colorspace": "lin_rec709",
            "mask": f"photos/{p['name']}.mask.png", "role": p["role"], "exposure": 0.0,
            "width": size, "height": size,
            "camera": p["camera"], "lights": photos_lights[p["name"]],
        })
    return {"format": "lookdev-packet/1", "name": recipe["name"], "description": recipe["description"],
            "units": "mm", "objects": objs, "photos": photos}


def write_toml(path, d):
    from lookdev.io.packet import write_packet_toml
    write_packet_toml(path, d)


def truth_slots(recipe):
    out = {}
    for s, v in recipe["slots"].items():
        if v.get("board"):
            out[s] = {"kind": "board", "model": "lambertian", "reflectance": list(v["reflectance"]),
                      "note": "open floor plane, plain diffuse in every pass"}
        elif "medium" in v:
            sp, sa, paper = MEDIA[v["medium"]]
            out[s] = {"kind": "translucent", "recipe": v["medium"], "source": f"{paper}, via {PBRT_SOURCE}",
                      "sigma_s_prime_mm": list(sp), "sigma_a_mm": list(sa), "phase": "isotropic (g=0)",
                      "ior": SURFACE_IOR, "roughness": v["roughness"], "roughness_meaning": "GGX alpha",
                      "boundary": "index-matched (Mitsuba null BSDF): no refraction, no Fresnel loss on transmission",
                      "surface": "wet reflection: GGX dielectric reflection (Mitsuba roughplastic, black base, "
                                 "int_ior 1.3) of direct light, added to the volume pass"}
        else:
            d = {"kind": "opaque", "diffuse": list(v["diffuse"])}
            if "roughness" in v:
                d.update({"model": "mitsuba roughplastic (GGX, nonlinear=false)", "ior": v["ior"],
                          "roughness": v["roughness"], "roughness_meaning": "GGX alpha"})
            else:
                d["model"] = "lambertian"
            out[s] = d
    return out


def _reusable(old_pk, old_truth, pdir, p, size):
    """The already rendered photo of the same name when its camera, lights (up to the auto-exposure
    scale) and size match the recipe: (light list as exposed, truth entry), else None."""
    if old_pk is None or p["name"] not in old_truth.get("photos", {}):
        return None
    olds = [o for o in old_pk["photos"] if o["name"] == p["name"]]
    if not olds or not (pdir / "photos" / f"{p['name']}.exr").is_file():
        return None
    o = olds[0]
    strip = lambda ls: [{k: v for k, v in l.items() if k != "intensity"} for l in ls]  # noqa: E731
    same = (o.get("width") == size and json.dumps(o["camera"], sort_keys=True) == json.dumps(p["camera"], sort_keys=True)
            and json.dumps(strip(o["lights"]), sort_keys=True) == json.dumps(strip(p["lights"]), sort_keys=True))
    scale = old_truth["photos"][p["name"]].get("light_scale")
    if not same or scale is None:
        return None
    if any(abs(a["intensity"] - _round_sig(b["intensity"] * scale, 3)) > 1e-9 * max(1.0, b["intensity"])
           for a, b in zip(o["lights"], p["lights"])):
        return None
    return o["lights"], dict(old_truth["photos"][p["name"]], role=p["role"], backlit=bool(p.get("backlit", False)))


def build_packet(recipe, out_root, q, size=160, log=print, reuse=False):
    """Render one packet into out_root/<name> (atomically). ``reuse``: keep the photos of an existing
    build whose camera and lights are unchanged (only roles and new photos change); they were
    rendered with the same recipe, so re-rendering them would only spend time."""
    import mitsuba as mi
    name = recipe["name"]
    old_dir = out_root / name
    old_pk = old_truth = None
    if reuse and (old_dir / "truth.json").is_file() and (old_dir / "packet.toml").is_file():
        import tomllib

        old_pk = tomllib.loads((old_dir / "packet.toml").read_text())
        old_truth = json.loads((old_dir / "truth.json").read_text())
    t_packet = time.time()
    tmp = out_root / f".tmp-{name}-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    (tmp / "geometry").mkdir(parents=True)
    (tmp / "photos").mkdir()
    for o in recipe["objects"]:
        m = make_geometry(o["geo"])
        if o["slot"] in food_slots(recipe):
            assert m.is_watertight, o["name"]
        m.export(tmp / "geometry" / f"{o['name']}.ply")
    lights = {p["name"]: [dict(l) for l in p["lights"]] for p in recipe["photos"]}
    write_toml(tmp / "packet.toml", packet_dict(recipe, lights, size))

    truth = {"format": "lookdev-references-truth/1", "packet": name, "units": "mm",
             "renderer": f"mitsuba {mi.__version__} ({mi.variant()})",
             "slots": truth_slots(recipe), "photos": {}}
    noise_desc = []
    for k, p in enumerate(recipe["photos"]):
        t0 = time.time()
        pn = p["name"]
        kept = _reusable(old_pk, old_truth, old_dir, p, size) if reuse else None
        if kept is not None:
            lights[pn], truth["photos"][pn] = kept
            for ext in (".exr", ".mask.png"):
                shutil.copy2(old_dir / "photos" / f"{pn}{ext}", tmp / "photos" / f"{pn}{ext}")
            noise_desc.append(f"{pn}={truth['photos'][pn]['noise_delta_e2000']:.2f}")
            log(f"  [{name}] {k + 1}/{len(recipe['photos'])} {pn}: kept (unchanged camera and lights)", flush=True)
            continue
        cov, albedo, normal = aux_images(tmp, pn, recipe, q.aux_spp)
        # Masks keep only pixels fully covered by food: silhouette pixels mix in the background
        # (and their coverage noise dominates the noise figure); they are not material evidence.
        mask = cov > 0.999
        mask_any = cov > 0.5
        if mask.sum() == 0:
            raise RuntimeError(f"{name}/{pn}: food not visible")
        # auto exposure from a cheap pre-pass
        pre = render_passes(tmp, pn, recipe, q, seed=1000 + k, scale_spp=q.expose_spp / max(q.med_spp, q.opaque_spp))
        lum = pre[..., 0] * 0.2126 + pre[..., 1] * 0.7152 + pre[..., 2] * 0.0722
        m_mean = float(np.nanmean(lum[mask]))
        target = EXPOSE_TARGET_BACKLIT if p.get("backlit") else EXPOSE_TARGET
        scale = _round_sig(target / max(m_mean, 1e-6), 2)
        for l in lights[pn]:
            l["intensity"] = _round_sig(l["intensity"] * scale, 3)
        write_toml(tmp / "packet.toml", packet_dict(recipe, lights, size))
        # Adaptive: add rounds of samples (1, 1, 2, 4 x base spp per half) until the noise figure
        # is under NOISE_STOP or the cap is reached; halves stay independent (distinct seeds).
        # Round 1 covers the frame; later rounds only the food's box (+margin): the background is
        # never fitted, so its samples are not worth the time.  counts = spp multiple per pixel.
        NAN_PIXELS[0] = 0
        box = crop_box(mask_any)
        x0, y0, bw, bh = box
        sums = [np.zeros((size, size, 3), np.float32) for _ in (0, 1)]
        counts = np.zeros((size, size), np.float32)
        spp_done, rounds, seeds = 0, 0, []
        for mult in q.rounds:
            t_round = time.time()
            crop = None if rounds == 0 else box
            for h in (0, 1):
                sd = 100 * k + 10 * rounds + h + 1
                seeds.append(sd)
                img = render_passes(tmp, pn, recipe, q, seed=sd, scale_spp=mult, crop=crop) * mult
                if crop is None:
                    sums[h] += img
                else:
                    sums[h][y0:y0 + bh, x0:x0 + bw] += img
            if crop is None:
                counts += mult
            else:
                counts[y0:y0 + bh, x0:x0 + bw] += mult
            spp_done += mult
            rounds += 1
            halves = [sm / counts[..., None] for sm in sums]
            den = [denoise(h, albedo, normal) for h in halves]
            nf = noise_figure(den[0], den[1], mask)
            nf_any = noise_figure(den[0], den[1], mask_any)
            log(f"    {pn}: {spp_done}x base spp per half -> noise {nf:.3f} (with silhouette {nf_any:.3f}) "
                f"({time.time() - t0:.0f}s)", flush=True)
            round_s = time.time() - t_round
            nxt = q.rounds[rounds] if rounds < len(q.rounds) else 0
            if nf < q.noise_stop or time.time() - t0 + round_s * nxt / mult > q.photo_seconds:
                break
        final = denoise(0.5 * (halves[0] + halves[1]), albedo, normal)
        write_exr(tmp / "photos" / f"{pn}.exr", final)
        write_mask(tmp / "photos" / f"{pn}.mask.png", mask)
        dt = time.time() - t0
        fm = float((final[..., 0] * 0.2126 + final[..., 1] * 0.7152 + final[..., 2] * 0.0722)[mask].mean())
        spp_info = ({"direct": q.opaque_spp * spp_done} if recipe.get("opaque") else
                    {"medium": q.med_spp * spp_done, "reflection": q.refl_spp * spp_done})
        truth["photos"][pn] = {
            "role": p["role"], "backlit": bool(p.get("backlit", False)),
            "noise_delta_e2000": round(nf, 4), "noise_target": NOISE_TARGET,
            "noise_delta_e2000_with_silhouette": round(nf_any, 4),
            "spp_per_half": spp_info, "halves": 2, "seeds": seeds, "rounds": rounds,
            "render_seconds": round(dt, 1), "light_scale": scale, "masked_mean_luminance": round(fm, 4),
            "mask_pixels": int(mask.sum()), "nan_pixels_zeroed": NAN_PIXELS[0],
            "food_box_xywh": list(box), "background_spp_per_half": (
                {"direct": q.opaque_spp} if recipe.get("opaque") else {"medium": q.med_spp, "reflection": q.refl_spp}),
        }
        noise_desc.append(f"{pn}={nf:.2f}")
        log(f"  [{name}] {k + 1}/{len(recipe['photos'])} {pn}: noise dE2000 {nf:.3f}, "
            f"masked mean {fm:.3f}, scale {scale}, {dt:.0f}s", flush=True)
    desc = recipe["description"] + "; noise (mean CIEDE2000 between denoised halves, in mask): " + ", ".join(noise_desc)
    pk = packet_dict(recipe, lights, size)
    pk["description"] = desc
    write_toml(tmp / "packet.toml", pk)
    truth["estimator"] = estimator_doc(recipe, q)
    truth["build_seconds"] = round(time.time() - t_packet, 1)
    (tmp / "truth.json").write_text(json.dumps(truth, indent=2) + "\n")
    dst = out_root / name
    if dst.exists():
        old = out_root / f".old-{name}-{os.getpid()}"
        dst.rename(old)
        tmp.rename(dst)
        shutil.rmtree(old)
    else:
        tmp.rename(dst)
    return truth


def estimator_doc(recipe, q):
    if recipe.get("opaque"):
        return {"passes": ["path integrator max_depth 2 (direct light only)"],
                "denoiser": "Intel OIDN RT, hdr, albedo+normal guides", "halves": 2}
    return {"passes": [f"volpathmis (spectral MIS) max_depth {q.max_depth} (no Russian roulette), null (index-matched) boundary, homogeneous medium with "
                       "sample_emitters, board diffuse",
                       "reflection: roughplastic black base, ior 1.3, GGX alpha=roughness, path max_depth 2"],
            "final": "OIDN(mean of the two raw halves)",
            "noise_figure": "mean CIEDE2000 between OIDN(half1) and OIDN(half2) inside the mask",
            "denoiser": "Intel OIDN RT (pyoidn), hdr, clean albedo+normal guides (64 spp AOV)"}


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m references.build", description=__doc__.split("\n")[0])
    ap.add_argument("packets", nargs="*", help="names to build (default: all)")
    ap.add_argument("--quick", action="store_true", help="very low spp into --out (default references/.quick)")
    ap.add_argument("--spp-scale", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=None)
    ap.add_argument("--size", type=int, default=160)
    ap.add_argument("--photo-seconds", type=float, default=None,
                    help="time budget per photo before no new sample round starts (default 150)")
    ap.add_argument("--list", action="store_true")
    ap.add_argument("--media", action="store_true",
                    help="print each medium's sigma_tr and diffusion length 1/sigma_tr per channel")
    ap.add_argument("--skip-existing", action="store_true", help="keep packets already built")
    ap.add_argument("--reuse", action="store_true",
                    help="keep already rendered photos whose camera and lights are unchanged (role edits, new photos)")
    a = ap.parse_args(argv)
    if a.list:
        for r in RECIPES:
            print(r["name"], "-", r["description"])
        return 0
    if a.media:
        print(f"{'medium':<24} {'sigma_tr R, G, B (1/mm)':<26} {'1/sigma_tr R, G, B (mm)':<24} red/blue length")
        for n in MEDIA:
            st = sigma_tr(n)
            print(f"{n:<24} {', '.join(f'{x:.3f}' for x in st):<26} "
                  f"{', '.join(f'{1 / x:.1f}' for x in st):<24} {st[2] / st[0]:.1f}")
        return 0
    out = a.out or (ROOT / ".quick" if a.quick else ROOT)
    out.mkdir(parents=True, exist_ok=True)
    variant = mb.ensure_variant()
    q = Quality(a.quick, a.spp_scale)
    if a.photo_seconds is not None:
        q.photo_seconds = a.photo_seconds
    by_name = {r["name"]: r for r in RECIPES}
    todo = [by_name[n] for n in a.packets if n in by_name] if a.packets else list(RECIPES)
    unknown = set(a.packets) - {r["name"] for r in RECIPES}
    if unknown:
        print("unknown packets:", ", ".join(sorted(unknown)), file=sys.stderr)
        return 2
    for stale in out.glob(".tmp-*"):
        shutil.rmtree(stale, ignore_errors=True)
    print(f"mitsuba variant {variant}; spp/half medium {q.med_spp} reflection {q.refl_spp} "
          f"opaque {q.opaque_spp}; {len(todo)} packets -> {out}", flush=True)
    for i, r in enumerate(todo):
        if a.skip_existing and (out / r["name"] / "truth.json").exists():
            print(f"[{i + 1}/{len(todo)}] {r['name']}: exists, skipped", flush=True)
            continue
        t = time.time()
        print(f"[{i + 1}/{len(todo)}] {r['name']} ...", flush=True)
        build_packet(r, out, q, a.size, reuse=a.reuse)
        print(f"[{i + 1}/{len(todo)}] {r['name']} done in {time.time() - t:.0f}s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

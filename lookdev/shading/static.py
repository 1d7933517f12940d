"""A photo's static data: everything material parameters do not change, built once (numpy).

One builder per term of the model (course notes chapter 2 sections 3-4, lighting chapter
sections 3-4), assembled by ``build_static`` into a ``StaticPhoto`` for ``shade``:

    gbuffer          covered supersamples: position, normal, view, object, face, barycentrics
    texture_fields   cellular / noise / browning fields and primvars in object space (textures)
    jitter_fields    per-object (hue, value) numbers (textures.jitter_numbers)
    direct_light     shadowed irradiance per light and projector (geometry.lights), the diffuse sum
    specular_lights  directions and irradiance of point-like lights (cards.specular)
    gummi_fields     thickness and unabsorbed light per Gummi light (gummi)
    scatter_groups   whole-surface irradiance and splat stencils per scatter grid (scatter)
    cards            reflection cards of the photo (cards.cards_for_photo)
    bounce           light from the open meshes (boards) onto the food (bounce.prepare)
    depth            the view ray's path inside the food and what lies behind ([depth_tint]; depth.view_depth)

Supersampling: the G-buffer is rasterised at ``ss`` x the resolution and the shaded samples
are box-averaged by ``model.resolve``, so silhouettes are antialiased like a path tracer's.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..geometry import camera as _camera
from ..geometry import raster as _raster
from ..geometry.lights import irradiance as _irradiance
from ..geometry.scene import Scene, face_normals, merged, surface_samples
from ..io.errors import LookdevError, warn
from ..io.preset import LOBE_SECTIONS, Preset
from . import bounce as _bounce
from . import cards as _cards
from . import crumb as _crumb
from . import depth as _depth
from . import gummi as _gummi
from . import scatter as _scatter
from . import textures as _tex
from .settings import RenderSettings


OPTIONAL_TERMS = ("scatter", "gummi", "cards", "specular", "bounce")   # terms whose static data is built on demand
CRUMB = "crumb"   # bread's crumb (issue #18): built on demand too, only where a preset has [crumb]
DEPTH = "depth_tint"   # view-depth tint (issue #13 ext. 2): built only where a preset has [depth_tint]
ROUGH = "rough_cards"   # GGX card reflection (issue #13): shaded only where a preset has reflection.roughness > 0
JITTER = "jitter"   # per-object hue / value jitter: applied only where a preset has jitter.hue or jitter.value > 0


class ScatterGroup(eqx.Module):
    """Static scatter data of one grid (one material, or a documented shared group)."""

    geom: _scatter.ScatterGeometry
    e_scatter: jax.Array     # (N,3) whole-surface irradiance, per-light scatter weights applied
    e_soft: jax.Array        # (N,3) whole-surface irradiance, all lights (softening pass)
    sample_slot: jax.Array   # (N,) i32 slot index of each surface sample
    sample_amount: jax.Array  # (N,) f32 texture/primvar weight of the scatter amount (pre-blur)
    pix: jax.Array           # (Pg,) i32 index into the static's shaded points
    voxel: jax.Array         # () f32 voxel edge (packet units); a leaf, so a new grid size does not retrace
    slots: tuple[int, ...] = eqx.field(static=True)
    # crumb march points read from this grid: (idx (M,8) i32, w (M,8) f32, rows (M,) i32 into the
    # flattened (Pc*STEPS) march points); None when no [crumb] preset uses the grid
    march: Any = None
    bounce_e: Any = None     # (N,S,3) bounce irradiance per board slot / its albedo (bounce.py); None: off


class StaticPhoto(eqx.Module):
    """Everything about one photo that does not depend on material parameters.

    Shaded points P are the covered supersamples, then padding up to a size bucket
    (:func:`pad_points`): padded points repeat the last real one, with ``pix`` = H*W (no pixel:
    ``resolve`` drops them) and ``weight`` 0; :func:`real_points` counts the real ones. Why: photos
    of a packet then share one traced and compiled shade program (and the fit's step maps one
    over its photos) instead of one per photo. Arrays (float32 unless noted):
      pix (P,) i32: flat pixel index (row-major, H*W; H*W on padding); slot (P,) i32; obj (P,) i32;
      pos, nrm, view (P,3): world position, unit normal, unit direction to the camera;
      e_diffuse (P,3): direct irradiance, all lights, shadowed;
      tex_cell, tex_noise, tex_brown, fleck, pv_scatter (P,): texture / primvar fields in [0,1];
      jitter (P,2): per-object (hue, value) random numbers in [-1,1];
      gummi_e (P,G,3) light reaching the point if nothing absorbed it (cosine factor applied);
      gummi_t (P,G) thickness travelled inside closed objects from the light;
      spec_l (P,S,3) unit directions to point-like lights; spec_e (P,S,3) their irradiance;
      card arrays (see cards.py) passed through ``cards``;
      terms: the optional terms built (build_static's ``terms``); the others are empty;
      lobes: how many scatter lobes ``shade`` computes (1 to 3, ``LOBE_SECTIONS`` order; static,
      so a photo whose presets have no ``[scatter2]`` never traces the extra blurs: ``used_lobes``).
      behind (H,W,3) or None: the background's share of each pixel, ``background.behind``; the fit
      and the render composite ``shade`` over it (``background.composite``), ``shade`` never does.
      bounce_e (P,S,3): bounce irradiance from the open meshes per emitting slot, divided by that
      slot's albedo (shading.bounce); None when not built (no ``[bounce]``, no board, or the
      packet / photo says ``bounce = false``), and then ``shade`` adds nothing.
      weight (P,) or None: how many of the ss^2 supersamples of its pixel each point stands for
      (adaptive supersampling, ``adaptive_on``: ss^2 for a smooth pixel's one centre point); None: 1.
      depth: depth.DepthData (view path length t (P,), w (P,), open (P,), behind (3,)) where a
      preset has ``[depth_tint]``; None otherwise, and then ``shade`` runs without the term.
    """

    pix: jax.Array
    slot: jax.Array
    obj: jax.Array
    pos: jax.Array
    nrm: jax.Array
    view: jax.Array
    e_diffuse: jax.Array
    tex_cell: jax.Array
    tex_noise: jax.Array
    tex_brown: jax.Array
    fleck: jax.Array
    pv_scatter: jax.Array
    jitter: jax.Array
    gummi_e: jax.Array
    gummi_t: jax.Array
    spec_l: jax.Array
    spec_e: jax.Array
    cards: Any
    groups: tuple[ScatterGroup, ...]
    height: int = eqx.field(static=True)
    width: int = eqx.field(static=True)
    ss: int = eqx.field(static=True)
    slot_names: tuple[str, ...] = eqx.field(static=True)
    terms: tuple[str, ...] = eqx.field(static=True, default=OPTIONAL_TERMS)   # optional terms built
    lobes: int = eqx.field(static=True, default=1)   # scatter lobes shaded (see used_lobes)
    behind: Any = None   # (H,W,3) f32 (1 - coverage) * dome radiance, None without a dome (background.py)
    crumb: Any = None   # crumb.CrumbData of the torn-face points, None without [crumb] (crumb_fields)
    bounce_e: Any = None     # (P,S,3) or None (see above)
    weight: Any = None       # (P,) f32 supersamples each point stands for (adaptive supersampling), None: 1 each
    depth: Any = None   # depth.DepthData of the shaded points, None without [depth_tint] (depth.view_depth)


# --------------------------------------------------------------------------- G-buffer

def gbuffer(scene: Scene, camera, H: int, W: int, ss: int = 1):
    """Rasterise the scene from a packet camera at (H*ss, W*ss).

    Returns dict of numpy arrays over covered samples: pix (P,) flat index into H*W,
    sub (P,) flat index into the supersampled image, pos (P,3), nrm (P,3) (facing the
    camera), obj (P,) object index, face (P,), bary (P,2); plus 'coverage' (H,W) in [0,1],
    and the raster's 'clip' (V,4) of the merged vertices with its 'near' / 'far' planes (the
    view-depth peel, depth.view_depth, reuses them so its first layer is this G-buffer's hit).
    """
    rs = _camera_raster(scene, camera, H, W, ss)
    g = _samples_at(rs, np.nonzero(rs["tri"] >= 0)[0])
    for k in ("coverage", "clip", "near", "far"):
        g[k] = rs[k]
    return g


def _camera_clip(scene: Scene, camera, Hs: int, Ws: int, shift: tuple[float, float] = (0.0, 0.0)):
    """(clip (V,4) of the merged vertices, F, face_obj, V, cam_p, proj, near, far): the camera's
    view at (Hs, Ws), near / far hugging the scene's bounding sphere (see :func:`_camera_raster`)."""
    V, F, face_obj = merged(scene)
    centre, radius = scene.bounding_sphere()
    cam_p = np.asarray(camera.position, np.float64)
    dist = float(np.linalg.norm(cam_p - centre))
    near = max(dist - radius * 1.05, radius * 1e-3, 1e-4)
    far = dist + radius * 1.05
    view, proj = _camera.camera_matrices(camera.position, camera.look_at, camera.up, camera.fov_y_deg, Hs, Ws, near, far)
    clip = _camera.to_clip(V, view, proj)
    if shift != (0.0, 0.0):
        # the picture moves by (-dx, -dy) pixels, so each pixel centre samples what lay at
        # (+dx, +dy) from it: sx = (x/w + 1) Ws/2 and sy = (1 - y/w) Hs/2 (row 0 at the top)
        clip = clip.copy()
        clip[:, 0] -= np.float32(2.0 * shift[0] / Ws) * clip[:, 3]
        clip[:, 1] += np.float32(2.0 * shift[1] / Hs) * clip[:, 3]
    return clip, F, face_obj, V, cam_p, proj, near, far


def photo_size(photo, scale: float) -> tuple[int, int]:
    """(H, W) of ``photo``'s statics at ``scale`` (before supersampling)."""
    return max(1, int(round(photo.height * scale))), max(1, int(round(photo.width * scale)))


def coverage_views(photo, ss: int) -> list:
    """The views :func:`camera_coverage` rasterizes for ``photo`` at ``ss``, as
    :func:`raster_plan` takes them: [(photo, 1, shift), ...], one per supersample."""
    offs = [(a + 0.5) / int(ss) - 0.5 for a in range(int(ss))]
    return [(photo, 1, (dx, dy)) for dy in offs for dx in offs]


def raster_plan(scene: Scene, views, scale: float, gummi_res: int | None = None) -> dict:
    """A raster plan for the statics of ``views`` [(photo, ss) or (photo, ss, shift), ...]:
    {(H, W): raster.Plan} for each raster size of their views, one Plan for all of them (the
    elementwise maximum of every view's ``raster.tile_items``, and a key buffer as large as the
    largest view). The views: each photo's camera at (H*ss, W*ss) (its G-buffer and view-depth
    peel; with a shift, one of :func:`camera_coverage`'s shifted rasters, :func:`coverage_views`)
    and, with ``gummi_res``, each of its Gummi lights' thickness-map view. Passed to
    :func:`build_static` (``raster_items``) and :func:`camera_coverage` (``min_items``), those
    views run one compiled raster program, whatever their size (issue 14): potato-sphere's fit
    compiled three before (its 160^2 residual views, 320^2 image views and 128^2 light views),
    and four to six before plans at all, one per size and bucket of tile items. A view so large
    that it rasterizes in windows is left out (and its size). Costs a triangle setup and a binning
    per view, no raster kernel; the static data are the same."""
    clips: dict = {}   # (H, W) -> [a function giving a view's (clip, faces), ...]
    for photo, ss, *shift in views:
        H, W = photo_size(photo, scale)
        shift = tuple(shift[0]) if shift else (0.0, 0.0)
        clips.setdefault((H * ss, W * ss), []).append(
            lambda ph=photo, s=(H * ss, W * ss), d=shift: _camera_clip(scene, ph.camera, *s, d)[:2])
    if gummi_res and any(o.closed for o in scene.objects):
        for photo in {id(v[0]): v[0] for v in views}.values():
            for L in _gummi_lights(photo_lights(photo)):
                def light(L=L):
                    frame, V, F = _gummi.light_view(L, scene, gummi_res)
                    return frame.clip(V), F
                clips.setdefault((int(gummi_res), int(gummi_res)), []).append(light)
    items = {}
    for size, makers in clips.items():
        per_view = [_raster.tile_items(*make(), size) for make in makers]
        if all(it is not None for it in per_view):
            items[size] = np.max(np.asarray(per_view), axis=0)
    if sum(len(clips[size]) for size in items) < 2:
        return {}
    shared = _raster.Plan(tuple(int(m) for m in np.max(np.asarray(list(items.values())), axis=0)),
                          (max(h for h, _ in items), max(w for _, w in items)))
    return {size: shared for size in items}


def _camera_raster(scene: Scene, camera, H: int, W: int, ss: int, shift: tuple[float, float] = (0.0, 0.0),
                   min_items=None) -> dict:
    """The camera's raster at (H*ss, W*ss) with what ``_samples_at`` needs: tri (Hs*Ws,) i32
    (-1 empty), bary (Hs*Ws,2), depth (Hs*Ws,) NDC z, the merged mesh, the camera position,
    the projection (4,4) and coverage (H,W) f32 = covered supersamples / ss^2. ``shift`` (dx, dy):
    sample each pixel that many pixels right of and below its centre (the image plane moves; the
    returned ``proj`` is the camera's own). ``min_items``: raster.rasterize's (a plan's, see
    :func:`raster_plan`)."""
    Hs, Ws = H * ss, W * ss
    clip, F, face_obj, V, cam_p, proj, near, far = _camera_clip(scene, camera, Hs, Ws, shift)
    N = np.concatenate([o.normals for o in scene.objects]).astype(np.float32)
    r = _raster.rasterize(clip, F, (Hs, Ws), min_items=min_items)   # host arrays: rasterize bins them in numpy
    tri = np.asarray(r.tri_id).reshape(-1)
    n_cov = _covered_per_pixel(tri, H, W, ss)
    return {"tri": tri, "bary": np.asarray(r.bary).reshape(-1, 2), "depth": np.asarray(r.depth).reshape(-1),
            "V": V, "F": F, "N": N, "face_obj": face_obj, "cam_p": cam_p, "proj": proj, "H": H, "W": W, "ss": ss,
            "n_cov": n_cov, "coverage": (n_cov / float(ss * ss)).astype(np.float32), "clip": clip, "near": near,
            "far": far}


def _covered_per_pixel(tri: np.ndarray, H: int, W: int, ss: int) -> np.ndarray:
    """(H,W) u16 covered supersamples of each pixel of the (H*ss, W*ss) raster ``tri`` (flat, -1
    empty). Summed as bytes one axis at a time: numpy's bool sum over two axes at once took
    ~0.1 s at 3072^2."""
    c = (tri >= 0).view(np.uint8).reshape(H, ss, W, ss)
    return c.sum(axis=1, dtype=np.uint16).sum(axis=2, dtype=np.uint16)


def _samples_at(rs: dict, covered: np.ndarray) -> dict:
    """The G-buffer (gbuffer's dict, no coverage) at the covered supersamples ``covered`` (P,),
    flat indices into the (H*ss, W*ss) raster ``rs`` (_camera_raster)."""
    V, F, N, cam_p, ss, W = rs["V"], rs["F"], rs["N"], rs["cam_p"], rs["ss"], rs["W"]
    Ws = W * ss
    t = rs["tri"][covered]
    b = rs["bary"][covered].astype(np.float64)
    w0 = 1.0 - b[:, 0] - b[:, 1]
    f = F[t]
    pos = V[f[:, 0]] * w0[:, None] + V[f[:, 1]] * b[:, :1] + V[f[:, 2]] * b[:, 1:]
    nrm = N[f[:, 0]] * w0[:, None] + N[f[:, 1]] * b[:, :1] + N[f[:, 2]] * b[:, 1:]
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    view_dir = cam_p[None] - pos
    view_dir /= np.maximum(np.linalg.norm(view_dir, axis=1, keepdims=True), 1e-12)
    # interpolated normals can tilt away at silhouettes; open meshes are seen from both sides
    facing = np.einsum("nc,nc->n", nrm, view_dir)
    # clearly back-facing (an open mesh seen from behind): flip; slightly (silhouette): make it tangent
    fc = facing[:, None]
    nrm = np.where(fc < -0.2, -nrm, nrm - np.minimum(fc, 0.0) * view_dir)
    nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    geo = _face_normals_at(rs, t)
    geo = np.where(np.einsum("nc,nc->n", geo, nrm)[:, None] < 0, -geo, geo)
    iy, ix = np.divmod(covered, Ws)
    pix = (iy // ss) * W + (ix // ss)
    return {"pix": pix.astype(np.int32), "sub": covered.astype(np.int32), "pos": pos.astype(np.float32),
            "nrm": nrm.astype(np.float32), "view": view_dir.astype(np.float32),
            "obj": rs["face_obj"][t].astype(np.int32), "face": t.astype(np.int32), "geo": geo.astype(np.float32),
            "bary": b.astype(np.float32)}


def _face_normals_at(rs: dict, t: np.ndarray) -> np.ndarray:
    """(len(t),3) f32 geometric normals of faces ``t``, faces the raster ``rs`` shows (its
    ``tri``): face_normals of those faces, once per raster. Why not the whole mesh: a 1.3M-face
    sphere shows half its faces, and the cross products were ~0.3 s of a render."""
    if "fn" not in rs:
        tri = rs["tri"]
        shown = np.zeros(len(rs["F"]), bool)
        shown[tri[tri >= 0]] = True
        idx = np.flatnonzero(shown)
        fn = np.zeros((len(rs["F"]), 3), np.float32)   # faces nothing shows: never looked up
        fn[idx] = face_normals(rs["V"], rs["F"][idx])
        rs["fn"] = fn
    return rs["fn"][t]


# Adaptive supersampling (RenderSettings.adaptive): a pixel whose ss x ss supersamples all lie on
# one smooth piece of one object is shaded once, at its centre (the centre supersample when ss is
# odd), with weight ss^2; silhouettes, folds, creases and light discontinuities keep every sample.
# The centre of a box equals the box average for shading that varies linearly across the pixel,
# so the error inside smooth regions is second order in the pixel size (see README Benchmarks).
ADAPTIVE_DEPTH_REL = 1e-4    # planar-depth residual allowed, relative to the centre's view depth
ADAPTIVE_DEPTH_SLOPE = 0.25  # ... plus this share of the depth change across the pixel
ADAPTIVE_COS = 0.9           # face normals within ~25 deg of the centre's (creases split)
ADAPTIVE_LIGHT_REL = 0.02    # neighbour pixels' irradiance within 2 % (shadow edges split)
ADAPTIVE_OFF_TERMS = ("cards", "specular", CRUMB)   # sharp view-dependent / marched detail: every sample


def _adaptive_split(rs: dict) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Split a raster's covered supersamples for adaptive supersampling (odd ss >= 3).

    Returns (first (P1,) i32 supersample indices to shade now, weight (P1,) f32 subsamples each
    stands for, rest (U, ss^2 - 1) i32 the other supersamples of the U uniform pixels in the
    order their centres appear in ``first[:U]``, which come first). A pixel is uniform when all
    its supersamples are covered by one object, their face normals agree (ADAPTIVE_COS) and
    their view depths fit a plane (ADAPTIVE_DEPTH_*: no fold or occlusion edge inside it).
    """
    H, W, ss = rs["H"], rs["W"], rs["ss"]
    Ws = W * ss
    k = ss * ss
    # the supersample ids of pixel p's block are base(p) + offs (row-major inside the block):
    # computed for the pixels that need them, not stored for all H*W (nor tri / depth copied per block)
    offs = (np.arange(ss)[:, None] * Ws + np.arange(ss)[None, :]).reshape(-1)
    base = lambda p: (p // W) * (ss * Ws) + (p % W) * ss  # noqa: E731
    tri_img = rs["tri"]
    n_cov = rs["n_cov"].reshape(-1)
    cand = np.nonzero(n_cov == k)[0]                               # fully covered pixels
    sc = base(cand)[:, None] + offs                                # (n, ss^2) supersample ids
    tc = tri_img[sc]
    c = k // 2                                                     # the centre supersample
    ok = np.all(rs["face_obj"][tc] == rs["face_obj"][tc[:, c:c + 1]], axis=1)
    # face normals within ADAPTIVE_COS of the centre's: a supersample on the centre's own face
    # agrees (|n.n| = 1), so only the others are looked up
    other = np.nonzero((tc != tc[:, c:c + 1]) & ok[:, None])
    fo = _face_normals_at(rs, tc[other])
    fc = _face_normals_at(rs, tc[other[0], c])
    ok[other[0][np.abs(np.einsum("nc,nc->n", fo, fc)) < ADAPTIVE_COS]] = False
    # linear view depth from NDC z: z_ndc = -P22 + P23 / d (camera.perspective)
    p22, p23 = float(rs["proj"][2, 2]), float(rs["proj"][2, 3])
    d = (p23 / (rs["depth"][sc].astype(np.float64) + p22)).reshape(len(cand), ss, ss)
    m = ss // 2
    gy = (d[:, -1, m] - d[:, 0, m]) / (ss - 1)
    gx = (d[:, m, -1] - d[:, m, 0]) / (ss - 1)
    oy, ox = np.meshgrid(np.arange(ss) - m, np.arange(ss) - m, indexing="ij")
    resid = np.abs(d - (d[:, m, m, None, None] + gy[:, None, None] * oy + gx[:, None, None] * ox)).max(axis=(1, 2))
    ok &= resid <= ADAPTIVE_DEPTH_REL * d[:, m, m] + ADAPTIVE_DEPTH_SLOPE * (np.abs(gx) + np.abs(gy))
    uni = cand[ok]
    others = n_cov > 0   # covered pixels only: an empty one adds no sample
    others[uni] = False
    rest_all = (base(np.nonzero(others)[0])[:, None] + offs).reshape(-1)
    rest_all = rest_all[tri_img[rest_all] >= 0]
    bu = base(uni)
    first = np.concatenate([bu + offs[c], rest_all]).astype(np.int32)
    weight = np.concatenate([np.full(len(uni), k, np.float32), np.ones(len(rest_all), np.float32)])
    rest = (bu[:, None] + np.delete(offs, c)).astype(np.int32)
    return first, weight, rest


def _light_split(e: np.ndarray, pix: np.ndarray, n_uni: int, H: int, W: int) -> np.ndarray:
    """Which of the first ``n_uni`` samples (uniform pixels' centres) sit where the irradiance
    ``e`` (P,3) changes by more than ADAPTIVE_LIGHT_REL against a 4-neighbour pixel (a shadow
    edge): (n_uni,) bool, True = shade every supersample of that pixel."""
    lum = e.sum(axis=1).astype(np.float64)
    img = np.full(H * W, np.nan)
    cnt = np.bincount(pix, minlength=H * W)
    img[cnt > 0] = (np.bincount(pix, lum, minlength=H * W)[cnt > 0] / cnt[cnt > 0])
    img = img.reshape(H, W)
    floor = 0.05 * float(np.nanmax(img)) if np.any(np.isfinite(img)) else 0.0
    pad = np.pad(img, 1, constant_values=np.nan)
    flag = np.zeros((H, W), bool)
    for dy, dx in ((0, 1), (2, 1), (1, 0), (1, 2)):
        nb = pad[dy:dy + H, dx:dx + W]
        den = np.maximum(np.maximum(img, nb), floor)
        with np.errstate(invalid="ignore"):
            flag |= np.abs(img - nb) > ADAPTIVE_LIGHT_REL * den
    return flag.reshape(-1)[pix[:n_uni]]


def _interp_vertex_attr(scene: Scene, g: dict, values_per_obj: list[np.ndarray | None], default: float) -> np.ndarray:
    """Interpolate a per-vertex scalar (one array per object, None = constant default) at the G-buffer."""
    b = g["bary"]
    if all(v is None for v in values_per_obj):
        # no object binds it (most presets): the same products and sums with the constant, without
        # the per-point gathers of faces and vertex values (bit-identical)
        d = np.float32(default)
        return (d * (1 - b[:, 0] - b[:, 1]) + d * b[:, 0] + d * b[:, 1]).astype(np.float32)
    vals = np.concatenate([v if v is not None else np.full(len(o.vertices), default, np.float32)
                           for o, v in zip(scene.objects, values_per_obj)]).astype(np.float32)
    _, F, _ = merged(scene)
    f = F[g["face"]]
    return (vals[f[:, 0]] * (1 - b[:, 0] - b[:, 1]) + vals[f[:, 1]] * b[:, 0] + vals[f[:, 2]] * b[:, 1]).astype(np.float32)


# --------------------------------------------------------------------------- build

def _slot_presets(scene: Scene, presets: dict[str, Preset], units: str) -> tuple[list[str], dict[str, Preset]]:
    slots = []
    for o in scene.objects:
        if o.slot not in slots:
            slots.append(o.slot)
    missing = [s for s in slots if s not in presets]
    if missing:
        raise LookdevError(f"no preset bound to material slot {missing[0]!r}", key=f"slot {missing[0]}")
    return slots, {s: presets[s].converted(units) for s in slots}


def _object_space(scene_obj, packet_obj, points: np.ndarray) -> np.ndarray:
    if packet_obj is None:
        return points
    m = np.linalg.inv(np.asarray(packet_obj.transform, np.float64))
    return (points @ m[:3, :3].T + m[:3, 3]).astype(np.float32)


def texture_fields(scene: Scene, g: dict, packet_objects: list, pre: dict[str, Preset]) -> dict[str, np.ndarray]:
    """(P,) float32 fields at the covered samples: tex_cell, tex_noise, tex_brown (object space, so
    food patterns stick to the food; textures.food_fields), pv_scatter (>= 0, default 1) and fleck
    (in [0, 1], default 0) from the presets' [primvars] bindings (warns when a mesh lacks one)."""
    P = len(g["pix"])
    out = {k: np.zeros(P, np.float32) for k in ("tex_cell", "tex_noise", "tex_brown")}
    for oi, o in enumerate(scene.objects):
        if not any(_tex.used_fields(pre[o.slot].values)):
            continue   # no pattern: no object-space transform of its points either (817k in a big render)
        sel = g["obj"] == oi
        if np.any(sel):
            po = _object_space(o, packet_objects[oi], g["pos"][sel])
            out["tex_cell"][sel], out["tex_noise"][sel], out["tex_brown"][sel] = _tex.food_fields(po, pre[o.slot].values)
    pv = _interp_vertex_attr(scene, g, [o.primvars.get(pre[o.slot].primvars.get("scatter", ""), None)
                                        for o in scene.objects], 1.0)
    fleck = _interp_vertex_attr(scene, g, [o.primvars.get(pre[o.slot].primvars.get("softening_mask", ""), None)
                                           for o in scene.objects], 0.0)
    for k in ("scatter", "softening_mask"):
        for o in scene.objects:
            want = pre[o.slot].primvars.get(k)
            if want and want not in o.primvars:
                warn(f"primvar {want!r} not found on mesh (available: {', '.join(o.primvars) or 'none'}); using its default",
                     file=o.mesh_file, key=f"primvars.{k}")
    out["pv_scatter"] = np.clip(pv, 0, None)
    out["fleck"] = np.clip(fleck, 0, 1)
    return out


def jitter_fields(scene: Scene, g: dict) -> np.ndarray:
    """(P,2) float32 per-object (hue, value) numbers in [-1, 1] (textures.jitter_numbers of the name)."""
    tab = np.array([_tex.jitter_numbers(o.name) for o in scene.objects], np.float32).reshape(-1, 2)
    return tab[g["obj"]] if len(g["pix"]) else np.zeros((0, 2), np.float32)


def dimpled(g: dict, nrm: np.ndarray, slot: np.ndarray, slots: list[str], pre: dict[str, Preset]) -> np.ndarray:
    """Normals (P,3) with the [surface] dimples (rotten food's pitted surface) where a slot has them."""
    if not len(g["pix"]):
        return nrm
    dim = np.array([pre[s].values["surface.dimple"] for s in slots], np.float32)[slot]
    if not np.any(dim > 0):
        return nrm
    scale = np.array([pre[s].values["surface.dimple_scale"] for s in slots])[slot]
    return _tex.dimple_normals(g["pos"], nrm, dim, scale)


def direct_light(lights: list, pos, nrm, geo, scene: Scene, st: RenderSettings) -> list[np.ndarray]:
    """Shadowed irradiance (P,3) of each light at the points (geometry.lights.irradiance), shared
    by the diffuse sum and the specular lobe."""
    P = len(pos)
    return [_irradiance(L, pos, nrm, scene, st.lights, geo_normals=geo) if P else np.zeros((0, 3), np.float32)
            for L in lights]


SPECULAR_KINDS = ("point", "distant", "rect", "sphere", "projector")


def photo_lights(photo) -> list:
    """The lights that shade ``photo``: its lights, then its projectors ([[photos.projectors]] are
    extra lights: diffuse, specular, Gummi and scatter take them with their own weights)."""
    return list(photo.lights) + list(getattr(photo, "projectors", ()))


def _specular_index(lights: list) -> list[int]:
    return [i for i, L in enumerate(lights) if L.kind in SPECULAR_KINDS]


def _gummi_lights(lights: list) -> list:
    return [L for L in lights if L.kind != "dome" and L.gummi > 0]


def light_layout(photos) -> tuple[int, int]:
    """(S, G): the most specular lights and the most Gummi lights any of ``photos`` has; every
    photo's ``spec_*`` and ``gummi_*`` arrays are padded to these with unlit lights (irradiance 0,
    which adds exactly 0) so that a packet's photos share one shade program (cards.card_layout says
    why)."""
    ls = [photo_lights(ph) for ph in photos]
    return (max((len(_specular_index(L)) for L in ls), default=0),
            max((len(_gummi_lights(L)) for L in ls), default=0))


def _pad_lights(a: np.ndarray, n: int) -> np.ndarray:
    """(P, k, ...) -> (P, max(k, n), ...), zeros after the k real lights."""
    if a.shape[1] >= n:
        return a
    return np.concatenate([a, np.zeros((a.shape[0], n - a.shape[1]) + a.shape[2:], a.dtype)], axis=1)


def specular_lights(lights: list, e_light: list[np.ndarray], pos) -> tuple[np.ndarray, np.ndarray]:
    """(spec_l (P,S,3) unit directions to the S point-like lights' centres, spec_e (P,S,3) their
    shadowed irradiance) for cards.specular."""
    P = len(pos)
    idx = _specular_index(lights)
    spec_l = np.zeros((P, len(idx), 3), np.float32)
    spec_e = np.zeros((P, len(idx), 3), np.float32)
    for j, i in enumerate(idx):
        L = lights[i]
        if L.kind == "distant":
            d = -np.asarray(L.direction, np.float32)[None].repeat(P, 0)
        else:
            d = np.asarray(L.position, np.float32)[None] - pos
        spec_l[:, j] = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        spec_e[:, j] = e_light[i]
    return spec_l, spec_e


def gummi_fields(lights: list, pos, nrm, scene: Scene, st: RenderSettings,
                 raster_items: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(gummi_e (P,G,3) unabsorbed light of each of the G Gummi lights, weight applied
    (gummi.gummi_light), gummi_t (P,G) thickness travelled inside closed objects from it
    (gummi.thickness_map_for_light, thickness_at with the seed's mapBlur)). ``raster_items``: a
    raster plan (:func:`raster_plan`)."""
    P = len(pos)
    gl = _gummi_lights(lights)
    gummi_e = np.zeros((P, len(gl), 3), np.float32)
    gummi_t = np.zeros((P, len(gl)), np.float32)
    if not P or not any(o.closed for o in scene.objects):
        return gummi_e, gummi_t
    for i, L in enumerate(gl):
        tmap = _gummi.thickness_map_for_light(L, scene, res=st.gummi_res, layers=st.gummi_layers,
                                              min_items=(raster_items or {}).get((st.gummi_res, st.gummi_res)))
        # with normals, thickness_at biases by one texel toward the right side per point
        gummi_t[:, i] = _gummi.thickness_at(tmap, pos, blur=st.gummi_blur, normals=nrm)
        gummi_e[:, i] = _gummi.gummi_light(L, pos, nrm) * L.gummi
    return gummi_e, gummi_t


CRUMB_SAMPLES = 20000   # surface samples per crumb object for the crust / inside distances (~1 per mm^2 on a roll)


def _object_dirs(packet_obj, dirs: np.ndarray) -> np.ndarray:
    """World directions (N,3) into the object's space (inverse transform's linear part), unit."""
    if packet_obj is None:
        return np.asarray(dirs, np.float32)
    m = np.linalg.inv(np.asarray(packet_obj.transform, np.float64))[:3, :3]
    d = np.asarray(dirs, np.float64) @ m.T
    return (d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-30)).astype(np.float32)


def _torn_weight(o, po, pre_o: Preset, points, geo, face=None, bary=None, g=None, scene=None) -> np.ndarray:
    """Torn-face weight (N,) in [0, 1] of one object's points: the preset's [primvars] torn_face
    (per-vertex, interpolated), else its [crumb] plane (crumb.plane_weight, object space), else 0."""
    name = pre_o.primvars.get("torn_face")
    if name:
        if name not in o.primvars:
            warn(f"primvar {name!r} not found on mesh (available: {', '.join(o.primvars) or 'none'}); no torn face",
                 file=o.mesh_file, key="primvars.torn_face")
            return np.zeros(len(points), np.float32)
        vals = np.asarray(o.primvars[name], np.float32)
        f = o.faces[face]
        return np.clip(vals[f[:, 0]] * (1 - bary[:, 0] - bary[:, 1]) + vals[f[:, 1]] * bary[:, 0]
                       + vals[f[:, 2]] * bary[:, 1], 0, 1).astype(np.float32)
    nrm = np.asarray(pre_o.values["crumb.plane_normal"], np.float64)
    if np.linalg.norm(nrm) == 0:
        return np.zeros(len(points), np.float32)
    tol = 2e-3 * float(np.linalg.norm(np.ptp(o.vertices, axis=0)))
    return _crumb.plane_weight(_object_space(o, po, points), _object_dirs(po, geo),
                               pre_o.values["crumb.plane_point"], nrm, tol)


def _deform_offsets(pre_o: Preset, x_obj: np.ndarray) -> np.ndarray:
    """The [crumb] deformation texture's offsets (N,3) at object-space points (crumb.deform_offsets),
    zeros without a texture. Parameter-free (deform_amount blends them in JAX)."""
    path = pre_o.deform_path()
    if path is None:
        return np.zeros((len(x_obj), 3), np.float32)
    from ..io.images import read_image

    img = read_image(path, key="crumb.deform")
    if img.shape[2] < 2:
        raise LookdevError("deformation texture needs two channels (R = new first axis, G = second)",
                           file=path, key="crumb.deform")
    return _crumb.deform_offsets(x_obj, img, pre_o.texts["crumb.deform_axes"], float(pre_o.values["crumb.deform_scale"]))


def crumb_fields(scene: Scene, g: dict, packet_objects: list, pre: dict[str, Preset], slot: np.ndarray,
                 slots: list[str], st: RenderSettings):
    """The crumb's static data (crumb.CrumbData) and its march points (world (Pc*STEPS,3), slot
    (Pc*STEPS,) i32) for the scatter grids, or (None, None) where no visible torn face has a
    [crumb] preset. Per closed object whose preset has [crumb]: the torn-face weight of its shaded
    points (``_torn_weight``), STEPS march points along each view ray ``crumb.depth`` deep
    (crumb.march_points), and at each the depth below the crust (nearest crust sample, the
    torn face excluded) with the crust's normal, and whether it is inside the mesh (nearest
    sample of the whole surface): crumb.nearest_surface. Parameter-free geometry, numpy."""
    rows = []
    for oi, o in enumerate(scene.objects):
        p_o = pre[o.slot]
        if "crumb" not in p_o.sections or p_o.values["crumb.amount"] <= 0 or not o.closed:
            continue
        sel = np.nonzero(g["obj"] == oi)[0]
        if not len(sel):
            continue
        # g's face indices are into the merged mesh; this object's faces start after the others'
        f0 = sum(len(x.faces) for x in scene.objects[:oi])
        w = _torn_weight(o, packet_objects[oi], p_o, g["pos"][sel], g["geo"][sel], g["face"][sel] - f0, g["bary"][sel])
        keep = w > 1e-3
        if not np.any(keep):
            continue
        sel, w = sel[keep], w[keep]
        sp, sn, _, sf, sb, sg = surface_samples(o, n=CRUMB_SAMPLES, seed=1000 + oi, return_faces=True)
        crust = _torn_weight(o, packet_objects[oi], p_o, sp, sg, sf, sb) < 0.5
        depth = float(p_o.values["crumb.depth"])
        x = _crumb.march_points(g["pos"][sel], g["view"][sel], depth)
        flat = x.reshape(-1, 3)
        s, n, _ = _crumb.nearest_surface(flat, sp[crust], sn[crust])
        _, _, outside = _crumb.nearest_surface(flat, sp, sn)
        po = packet_objects[oi]
        rows.append(dict(pix=sel.astype(np.int32), weight=w, x_world=x,
                         x=_object_space(o, po, flat).reshape(x.shape), n=_object_dirs(po, n).reshape(x.shape),
                         s=np.minimum(s, 1e6).reshape(x.shape[:2]),
                         inside=(~outside).astype(np.float32).reshape(x.shape[:2]),
                         dt=np.full(len(sel), depth / _crumb.STEPS, np.float32),
                         dx=_deform_offsets(p_o, _object_space(o, po, flat)).reshape(x.shape)))
    if not rows:
        return None, None
    cat = {k: np.concatenate([r[k] for r in rows]) for k in rows[0]}
    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    cr = _crumb.CrumbData(pix=jnp.asarray(cat["pix"]), weight=f32(cat["weight"]), x=f32(cat["x"]), n=f32(cat["n"]),
                          s=f32(cat["s"]), inside=f32(cat["inside"]), dt=f32(cat["dt"]),
                          # no deformation texture anywhere: no dx, the program without it (bit-identical)
                          dx=f32(cat["dx"]) if any(pre[o.slot].deform_path() for o in scene.objects) else None)
    m_slot = np.repeat(slot[cat["pix"]], _crumb.STEPS).astype(np.int32)
    return cr, (cat["x_world"].reshape(-1, 3), m_slot)


def _warn_open_translucent(scene: Scene, slots: list[str], pre: dict[str, Preset]) -> None:
    for s in slots:
        if pre[s].values["gummi.amount"] > 0 or pre[s].values["scatter.amount"] > 0:
            for o in scene.objects:
                if o.slot == s and not o.closed:
                    warn(f"translucent slot {s!r} is bound to an open mesh; it only occludes (no thickness)",
                         file=o.mesh_file, key=f"objects.{o.name}.mesh")


def scatter_groups(packet, scene: Scene, slots: list[str], obj_slot: np.ndarray, slot: np.ndarray, pos, lights: list,
                   pre: dict[str, Preset], packet_objects: list, st: RenderSettings,
                   max_distance: dict[str, float] | None, lobes: int = 1,
                   march: tuple[np.ndarray, np.ndarray] | None = None, bounce=None,
                   no_point: int | None = None) -> tuple[ScatterGroup, ...]:
    """One ScatterGroup per scatter grid: one per slot unless the packet's scatter_groups share
    one. Whole-surface samples of the group's closed objects, their irradiance (all lights for
    softening; times each light's scatter weight for scatter), texture weights of the scatter
    amount, and the splat stencils (scatter.prepare) sized for ``max_distance`` (default twice
    the largest distance of the first ``lobes`` scatter lobes a slot's preset has). ``march``:
    (points (M,3) world, slot (M,) i32) of the crumb's march points, given read stencils in the
    grid of their slot (crumb_fields). ``bounce`` (a bounce.Bounce or None): its irradiance at
    the samples too, so board light scatters. ``no_point``: a padding shaded point's index
    (:func:`pad_points`); each group's own rows (pix, geom.idx_pix / w_pix) are padded to a size
    bucket of theirs, the extra ones reading the grid like the group's last point and writing
    that padding point (never a pixel). None: unpadded."""
    spec: list[tuple[int, ...]] = []
    grouped = set()
    for grp in (packet.scatter_groups if packet is not None else ()):
        idx = tuple(slots.index(s) for s in grp if s in slots)
        if idx:
            spec.append(idx)
            grouped |= set(idx)
    spec += [(i,) for i in range(len(slots)) if i not in grouped]
    groups = []
    for gs in spec:
        objs = [oi for oi, o in enumerate(scene.objects) if obj_slot[oi] in gs and o.closed]
        pix_sel = np.nonzero(np.isin(slot, gs))[0].astype(np.int32)
        if not objs or len(pix_sel) == 0:
            continue
        area_tot = sum(scene.objects[oi].area for oi in objs)
        pts, nms, ars, sslot, samt, geos = [], [], [], [], [], []
        for oi in objs:
            o = scene.objects[oi]
            n = max(64, int(st.surface_samples * o.area / area_tot))
            p_, n_, a_, _, _, g_ = surface_samples(o, n=n, seed=oi, return_faces=True)
            pts.append(p_), nms.append(n_), ars.append(a_), geos.append(g_)
            sslot.append(np.full(len(p_), obj_slot[oi], np.int32))
            v = pre[o.slot].values
            cell, noise, _ = _tex.food_fields(_object_space(o, packet_objects[oi], p_), v)
            samt.append((1 - v["texture.cellular_scatter"] * cell) * (1 - v["texture.noise_scatter"] * noise))
        pts, nms, ars, geos = np.concatenate(pts), np.concatenate(nms), np.concatenate(ars), np.concatenate(geos)
        e_sc = np.zeros((len(pts), 3), np.float32)
        e_so = np.zeros((len(pts), 3), np.float32)
        for L in lights:
            e = _irradiance(L, pts, nms, scene, st.lights, geo_normals=geos)
            e_sc += L.scatter * e
            e_so += e
        md = 0.0
        for si in gs:
            v = pre[slots[si]].values
            # the margin of the largest lobe this slot switches on (lobe 1 always, as before)
            lobe_d = max([v["scatter.distance"]] + [v[f"{sec}.distance"] for sec in LOBE_SECTIONS[1:lobes]
                                                     if sec in pre[slots[si]].sections])
            want = (max_distance or {}).get(slots[si], 2.0 * lobe_d)
            md = max(md, want, v["diffuse.softening_distance"] * 2)
        md = max(md, 1e-3 * float(np.linalg.norm(np.ptp(pts, axis=0))))
        pix_pts = pos[pix_sel]
        if no_point is not None:
            gpad = pad_points(len(pix_sel), no_point)
            pix_pts, pix_sel = gpad(pix_pts), gpad(pix_sel, no_point)
        geom = _scatter.prepare(pts, ars, pix_pts, md, resolution=st.grid)
        mst = None
        if march is not None and np.any(np.isin(march[1], gs)):
            rows = np.nonzero(np.isin(march[1], gs))[0]
            m_idx, m_w = _scatter.splat_weights(geom.layout, march[0][rows])
            mst = (jnp.asarray(m_idx), jnp.asarray(m_w), jnp.asarray(rows.astype(np.int32)))
        # The layout is static (hashed) in the jitted pytree; its origin and voxel only matter when
        # the splat weights are built (done above), so keep only its shape there and pass the voxel
        # as an array (distances are divided by it in shade): one compile per grid shape.
        voxel = float(geom.layout.voxel)
        geom = dataclasses.replace(geom, layout=_scatter.GridLayout(origin=(0.0, 0.0, 0.0), voxel=1.0,
                                                                    shape=geom.layout.shape))
        dev = _raster.to_device
        groups.append(ScatterGroup(geom=geom, e_scatter=dev(e_sc), e_soft=dev(e_so),
                                   sample_slot=dev(np.concatenate(sslot)),
                                   sample_amount=dev(np.concatenate(samt), np.float32),
                                   pix=dev(pix_sel), voxel=dev(voxel, np.float32),
                                   slots=tuple(int(x) for x in gs), march=mst,
                                   bounce_e=None if bounce is None else dev(bounce.at(pts, nms, geos))))
    return tuple(groups)


def used_terms(presets: dict[str, Preset]) -> frozenset[str]:
    """The optional terms whose static data the presets need (of ``OPTIONAL_TERMS``, and
    ``CRUMB`` where a preset has a ``[crumb]`` section with amount > 0, ``DEPTH`` where one has a
    ``[depth_tint]`` section with amount > 0, ``JITTER`` where one has a jitter amount).

    A term whose strength is 0 in every preset contributes exactly 0 (scatter and softening:
    amount / softening 0; Gummi: amount 0; cards and coat: strength 0; specular: strength 0),
    so leaving its static data out renders bit-identically and saves its build (Gummi's
    thickness maps, the scatter grids' whole-surface irradiance, the cards). The jitter at zero
    amounts returns the albedo exactly (textures.apply_jitter), so skipping it is bit-identical
    too, and saves its Oklab round trip (and a fit's derivatives through it) at every point.
    """
    out = set()
    for p in presets.values():
        v = p.values
        if v["diffuse.softening"] > 0 or any(v[f"{sec}.amount"] > 0 for sec in LOBE_SECTIONS):
            out.add("scatter")
        if v["gummi.amount"] > 0:
            out.add("gummi")
        if v["reflection.strength"] > 0 or v["coat.strength"] > 0:
            out.add("cards")
        if v["specular.strength"] > 0:
            out.add("specular")
        if "crumb" in p.sections and v["crumb.amount"] > 0:
            out.add(CRUMB)
        if v["bounce.amount"] > 0:
            out.add("bounce")
        if "depth_tint" in p.sections and v["depth_tint.amount"] > 0:
            out.add(DEPTH)
        if v["reflection.roughness"] > 0:   # also at strength 0: a fit may raise the strength
            out.add(ROUGH)
        if v["jitter.hue"] != 0 or v["jitter.value"] != 0:
            out.add(JITTER)
    return frozenset(out)


def terms_of_keys(keys) -> frozenset[str]:
    """The optional terms that fitting ``keys`` (preset keys) can switch on."""
    prefix = {"scatter.": "scatter", "scatter2.": "scatter", "scatter3.": "scatter", "diffuse.softening": "scatter",
              "gummi.": "gummi", "reflection.": "cards", "coat.": "cards", "specular.": "specular", "crumb.": CRUMB,
              "bounce.": "bounce", "depth_tint.": DEPTH, "reflection.roughness": ROUGH,
              "jitter.": JITTER}
    return frozenset(t for k in keys for pre, t in prefix.items() if k.startswith(pre))


def used_lobes(presets: dict[str, Preset]) -> int:
    """How many scatter lobes (1 to 3) ``shade`` must compute for ``presets``: one past the last
    lobe section (``[scatter2]``, ``[scatter3]``) any preset has, else 1 (the seed's one lobe).

    Static like ``used_terms``: presets without extra lobes trace exactly the one-lobe program,
    so they render bit-identically to the renderer before lobes existed. A lobe below the
    count that a preset lacks has amount 0 there (its ``off``) and adds exactly 0.
    """
    n = 1
    for p in presets.values():
        for i, sec in enumerate(LOBE_SECTIONS[1:], start=2):
            if sec in p.sections:
                n = max(n, i)
    return n


def lobes_of_keys(keys) -> int:
    """The lobe count fitting ``keys`` needs (``scatter3.*`` -> 3, ``scatter2.*`` -> 2, else 1)."""
    n = 1
    for k in keys:
        sec = k.split(".")[0]
        if sec in LOBE_SECTIONS:
            n = max(n, LOBE_SECTIONS.index(sec) + 1)
    return n


def adaptive_on(st: RenderSettings, terms) -> bool:
    """Whether build_static shades adaptively (RenderSettings.adaptive): an odd ss >= 3 and none
    of ADAPTIVE_OFF_TERMS built (card reflections, the specular lobe and the crumb have detail
    inside a smooth surface that neither the geometry nor the irradiance predicts)."""
    return bool(st.adaptive) and st.ss >= 3 and st.ss % 2 == 1 and not (set(terms) & set(ADAPTIVE_OFF_TERMS))


def build_static(packet, scene: Scene, photo, presets: dict[str, Preset], settings: RenderSettings | str = "final",
                 scale: float = 1.0, max_distance: dict[str, float] | None = None,
                 terms: frozenset[str] | None = None, lobes: int | None = None,
                 shared_layout: bool = True, raster_items: dict | None = None) -> StaticPhoto:
    """Everything about ``photo`` that material parameters do not change (see StaticPhoto).

    ``presets`` maps slot -> Preset (non-fitted settings such as texture scales and primvar
    bindings are baked here). ``max_distance`` (slot -> packet units) sizes the scatter grid
    margin when a fit may grow the distance; default 2x the preset's distance. ``terms``: the
    optional terms to build (default :func:`used_terms` of the presets; a fit adds the terms
    its keys can switch on); the others get empty static data and shade to exactly 0.
    ``lobes``: scatter lobes to shade, 1 to 3 (default :func:`used_lobes` of the presets).
    ``shared_layout``: the photo's cards and lights laid out like every photo of ``packet``
    (cards.card_layout, :func:`light_layout`: dark cards and unlit lights where this photo has
    fewer), so the packet's photos run one shade program; False: the photo's own only (a fit's
    residual statics: the step shades the fit photos only). ``raster_items``: a raster plan of
    the views built with this one (:func:`raster_plan`); the same static data, fewer compiles.
    """
    st = RenderSettings.named(settings)
    units = packet.units if packet is not None else scene.units
    slots, pre = _slot_presets(scene, presets, units)
    terms = used_terms(pre) if terms is None else frozenset(terms)
    lobes = used_lobes(pre) if lobes is None else int(lobes)
    if not 1 <= lobes <= len(LOBE_SECTIONS):
        raise LookdevError(f"lobes must be 1 to {len(LOBE_SECTIONS)}, got {lobes}", key="lobes")
    H, W = photo_size(photo, scale)
    min_items = (raster_items or {}).get((H * st.ss, W * st.ss))
    rs = _camera_raster(scene, photo.camera, H, W, st.ss, min_items=min_items)
    adaptive = adaptive_on(st, terms)
    if adaptive:
        first, weight, rest = _adaptive_split(rs)
    else:
        first, weight, rest = np.nonzero(rs["tri"] >= 0)[0], None, None
    g = _samples_at(rs, first)
    if len(g["pix"]) == 0:
        warn("no object is visible from this camera", key=f"{getattr(photo, 'key', '')}.camera")
    obj_slot = np.array([slots.index(o.slot) for o in scene.objects], np.int32)
    slot = obj_slot[g["obj"]]
    pobjs = list(packet.objects) if packet is not None else [None] * len(scene.objects)

    nrm = dimpled(g, g["nrm"], slot, slots, pre)
    lights = photo_lights(photo)
    e_light = direct_light(lights, g["pos"], nrm, g["geo"], scene, st)
    if adaptive and lights and len(rest):
        # second pass of adaptive supersampling: every supersample where the light changes fast
        split = _light_split(np.sum(e_light, axis=0), g["pix"], len(rest), H, W)
        extra = rest[split].reshape(-1)
        extra = extra[rs["tri"][extra] >= 0]
        if len(extra):
            g2 = _samples_at(rs, extra)
            nrm2 = dimpled(g2, g2["nrm"], obj_slot[g2["obj"]], slots, pre)
            e2 = direct_light(lights, g2["pos"], nrm2, g2["geo"], scene, st)
            weight[:len(rest)][split] = 1.0
            g = {k: np.concatenate([g[k], g2[k]]) for k in g}
            nrm = np.concatenate([nrm, nrm2])
            e_light = [np.concatenate([a, b]) for a, b in zip(e_light, e2)]
            weight = np.concatenate([weight, np.ones(len(extra), np.float32)])
            slot = obj_slot[g["obj"]]
    g["coverage"] = rs["coverage"]
    pos, geo = g["pos"], g["geo"]
    tex = texture_fields(scene, g, pobjs, pre)
    jitter = jitter_fields(scene, g)
    e_diffuse = np.sum(e_light, axis=0).astype(np.float32) if lights else np.zeros((len(pos), 3), np.float32)
    spec_l, spec_e = specular_lights(lights if "specular" in terms else [], e_light, pos)
    gummi_e, gummi_t = gummi_fields(lights if "gummi" in terms else [], pos, nrm, scene, st, raster_items)
    _warn_open_translucent(scene, slots, pre)
    cards = _cards.cards_for_photo(photo) if "cards" in terms else []
    if shared_layout and packet is not None and len(packet.photos) > 1:
        if "cards" in terms:
            cards = _cards.laid_out(cards, _cards.card_layout(packet.photos))
        if "specular" in terms or "gummi" in terms:
            n_spec, n_gummi = light_layout(packet.photos)
            if "specular" in terms:
                spec_l, spec_e = _pad_lights(spec_l, n_spec), _pad_lights(spec_e, n_spec)
            if "gummi" in terms:
                gummi_e, gummi_t = _pad_lights(gummi_e, n_gummi), _pad_lights(gummi_t, n_gummi)
    crumb, march = crumb_fields(scene, g, pobjs, pre, slot, slots, st) if CRUMB in terms else (None, None)
    bounce = bounce_light(packet, scene, photo, lights, obj_slot, len(slots), st) if "bounce" in terms else None
    pad = pad_points(len(pos), H * W)   # every per-point array is padded to this (see pad_points)
    groups = scatter_groups(packet, scene, slots, obj_slot, slot, pos, lights, pre, pobjs, st, max_distance, lobes,
                            march=march, bounce=bounce, no_point=pad.size - 1 if pad.size else None
                            ) if "scatter" in terms else ()
    depth = None
    if DEPTH in terms and len(pos):
        cam = photo.camera
        fwd = np.asarray(cam.look_at, np.float64) - np.asarray(cam.position, np.float64)
        from .background import dome_radiance

        depth = _depth.view_depth(scene, rs["clip"], (H * st.ss, W * st.ss), g["sub"], g["view"],
                                  fwd / np.linalg.norm(fwd), rs["near"], rs["far"], dome_radiance(photo),
                                  layers=st.gummi_layers,   # layer 0 is the camera raster already made
                                  first=(rs["depth"].reshape(H * st.ss, W * st.ss), rs["tri"].reshape(H * st.ss, W * st.ss)),
                                  min_items=min_items)
    bounce_e = None
    if bounce is not None:   # food points only: a board does not light itself (planar) here
        food = np.array([o.closed for o in scene.objects], bool)[g["obj"]]
        bounce_e = np.zeros((len(pos), len(slots), 3), np.float32)
        bounce_e[food] = bounce.at(pos[food], nrm[food], geo[food])

    # to_device: jnp.asarray would compile a tiny XLA program per new array shape
    f32 = lambda a: _raster.to_device(a, np.float32)  # noqa: E731
    return StaticPhoto(
        pix=_raster.to_device(pad(g["pix"], H * W)), slot=_raster.to_device(pad(slot)),
        obj=_raster.to_device(pad(g["obj"])), pos=f32(pad(pos)), nrm=f32(pad(nrm)),
        view=f32(pad(g["view"])), e_diffuse=f32(pad(e_diffuse)), tex_cell=f32(pad(tex["tex_cell"])),
        tex_noise=f32(pad(tex["tex_noise"])), tex_brown=f32(pad(tex["tex_brown"])), fleck=f32(pad(tex["fleck"])),
        pv_scatter=f32(pad(tex["pv_scatter"])), jitter=f32(pad(jitter)), gummi_e=f32(pad(gummi_e)),
        gummi_t=f32(pad(gummi_t)), spec_l=f32(pad(spec_l)), spec_e=f32(pad(spec_e)),
        cards=cards, groups=groups, height=H, width=W, ss=st.ss,
        slot_names=tuple(slots),
        terms=tuple(t for t in (*OPTIONAL_TERMS, CRUMB, DEPTH, ROUGH, JITTER) if t in terms), lobes=lobes, crumb=crumb,
        behind=_behind(g["coverage"], photo), bounce_e=None if bounce_e is None else f32(pad(bounce_e)),
        weight=None if weight is None else f32(pad(weight, 0.0)),
        depth=None if depth is None else _depth.DepthData(t=f32(pad(depth.t)), w=f32(pad(depth.w)),
                                                           open=f32(pad(depth.open)), behind=depth.behind))


def pad_points(n: int, no_pixel: int):
    """The padding of ``n`` shaded points up to the raster size bucket of n + 1 (8 steps per
    octave, at most 12.5 % more points to shade): a function ``pad(a, fill=None)`` that pads a
    host or device array's first axis (length n) by repeating its last row (finite values the
    shade maths takes as any real point's), or with ``fill``. ``no_pixel`` (H*W) is the ``pix``
    of a padded point. No real point is ever padding, so at least one padded point exists; a
    photo without points (nothing visible) stays unpadded."""
    size = _raster._bucket(n + 1) if n else 0

    def pad(a, fill=None):
        if size == n:
            return a
        a = np.asarray(a)
        if fill is None:
            tail = np.repeat(a[-1:], size - n, axis=0)
        else:
            tail = np.full((size - n,) + a.shape[1:], fill, a.dtype)
        return np.concatenate([a, tail])

    pad.size = size
    return pad


def real_points(st: StaticPhoto) -> int:
    """How many of ``st``'s shaded points are real (the first ones; the rest are padding, see
    :func:`pad_points`). Host-side."""
    return int(np.count_nonzero(np.asarray(st.pix) < st.height * st.width))


# StaticPhoto's arrays with one row per shaded point (padded by build_static); depth's t, w, open
# and each scatter group's pix / geom.idx_pix / geom.w_pix are the others
POINT_FIELDS = ("pix", "slot", "obj", "pos", "nrm", "view", "e_diffuse", "tex_cell", "tex_noise", "tex_brown",
                "fleck", "pv_scatter", "jitter", "gummi_e", "gummi_t", "spec_l", "spec_e", "bounce_e", "weight")


def unpadded(st: StaticPhoto) -> StaticPhoto:
    """``st`` with its padding removed (:func:`pad_points`): every per-point array cut to the
    real points, for host-side analysis of a photo's points (``shade`` takes either)."""
    n = real_points(st)
    if n == st.pix.shape[0]:
        return st
    cut = {f: getattr(st, f)[:n] for f in POINT_FIELDS if getattr(st, f) is not None}
    groups = []
    for gr in st.groups:
        m = int(np.count_nonzero(np.asarray(gr.pix) < n))
        geom = dataclasses.replace(gr.geom, idx_pix=gr.geom.idx_pix[:m], w_pix=gr.geom.w_pix[:m])
        groups.append(eqx.tree_at(lambda g: (g.pix, g.geom), gr, (gr.pix[:m], geom)))
    depth = None if st.depth is None else _depth.DepthData(t=st.depth.t[:n], w=st.depth.w[:n],
                                                             open=st.depth.open[:n], behind=st.depth.behind)
    return dataclasses.replace(st, **cut, groups=tuple(groups), depth=depth)


def _behind(cov: np.ndarray, photo):
    from .background import behind, dome_radiance

    b = behind(cov, dome_radiance(photo))
    return None if b is None else _raster.to_device(b, np.float32)


def bounce_light(packet, scene: Scene, photo, lights: list, obj_slot: np.ndarray, n_slots: int,
                 st: RenderSettings):
    """The photo's implied bounce lights (shading.bounce.prepare), or None where the packet or
    photo switches them off (``bounce = false``; the photo's key wins) or nothing bounces."""
    on = getattr(photo, "bounce", None)
    if on is None:
        on = getattr(packet, "bounce", True) if packet is not None else True
    if not on or all(o.closed for o in scene.objects):
        return None
    return _bounce.prepare(scene, lights, obj_slot, n_slots, st.lights)


def camera_coverage(scene: Scene, photo, scale: float, ss: int, min_items=None) -> np.ndarray:
    """(H, W) float32 covered supersamples / ss^2 of ``photo``'s camera at ``scale`` (H, W as
    :func:`build_static` sizes them): :func:`coverage` of a static built at ``ss``, from the raster
    alone (the fit judges "fully covered" at the images' supersampling when its residual samples
    fewer points).

    Rasterized at (H, W), once per supersample with the image plane shifted by the supersample's
    offset from the pixel centre, instead of once at (H*ss, W*ss): the raster program at (H, W) is
    the one the residual's static compiled already, where a raster at (H*ss, W*ss) would compile
    one of its own on the fit's critical path (~1.5 s with an empty compile cache, issue 14). The
    sample points are the same; a sample exactly on a triangle edge may go to the other side.
    ``min_items``: raster.rasterize's, a plan's for (H, W) that holds :func:`coverage_views`
    (the shifted views' counts may fall in other buckets than the unshifted view's).
    """
    H, W = photo_size(photo, scale)
    covered = sum(_camera_raster(scene, photo.camera, H, W, 1, shift, min_items)["coverage"]
                  for _, _, shift in coverage_views(photo, ss))
    return (covered / float(ss * ss)).astype(np.float32)


def coverage(st: StaticPhoto) -> np.ndarray:
    """(H, W) float32 antialiased fraction of each pixel covered by any geometry the camera sees
    (food and open meshes such as boards alike): covered supersamples / ss^2."""
    n = real_points(st)
    w = None if st.weight is None else np.asarray(st.weight, np.float64)[:n]
    c = np.bincount(np.asarray(st.pix)[:n], weights=w, minlength=st.height * st.width) / float(st.ss * st.ss)
    return c.reshape(st.height, st.width).astype(np.float32)

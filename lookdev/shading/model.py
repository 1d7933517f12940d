"""The Ratatouille food shading model, assembled: static per-photo data, then ``shade``.

Data flows one way (docs/architecture.md):

    build_static(packet, scene, photo, presets)   # numpy, once per photo: G-buffer, shadows,
        -> StaticPhoto                             # whole-surface irradiance, grids, thickness
    shade(params, static) -> (H, W, 3)             # pure JAX, differentiable, jit once

Radiance of a shaded point (all terms per RGB channel, lights summed):

    albedo   = diffuse.color * textures * browning, jittered per object
    E        = direct irradiance at the point (shadowed)
    E_soft   = normalised short blur of whole-surface irradiance (softening_distance, no tint)
    diffuse  = albedo / pi * mix(E, E_soft, softening * (1 - fleck mask))
    scatter  = amount * post_tint * blur(pre_tint * E_surface; distance) / pi
    base     = smooth_max(diffuse, scatter; blend)                  (blend.py)
    gummi    = gummi.amount * albedo / pi * sum_l w_l E0_l exp(-falloff t_l) g_l   (gummi.py)
    cards    = reflection.strength * F(ior) * card radiance (rect/disk/sphere/dome cards)
    coat     = the same card response of the oily coat (its own strength, softness, ior)
    specular = specular.strength * GGX lobe of point-like lights
    L        = (base + gummi) * (1 - F_coat) + cards + coat + specular

Supersampling: the G-buffer is rasterised at ``ss`` x the resolution and the shaded
samples are box-averaged, so silhouettes are antialiased like a path tracer's pixels.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import blend as _blend
from ..geometry import camera as _camera
from ..geometry import raster as _raster
from . import scatter as _scatter
from ..io.errors import LookdevError, warn
from ..geometry.lights import irradiance as _irradiance
from ..io.preset import PARAMS, Preset, to_params
from ..geometry.scene import Scene, face_normals, merged, surface_samples
from .settings import RenderSettings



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


class StaticPhoto(eqx.Module):
    """Everything about one photo that does not depend on material parameters.

    Shaded points P are the covered supersamples. Arrays (float32 unless noted):
      pix (P,) i32: flat pixel index (row-major, H*W); slot (P,) i32; obj (P,) i32;
      pos, nrm, view (P,3): world position, unit normal, unit direction to the camera;
      e_diffuse (P,3): direct irradiance, all lights, shadowed;
      tex_cell, tex_noise, tex_brown, fleck, pv_scatter (P,): texture / primvar fields in [0,1];
      jitter (P,2): per-object (hue, value) random numbers in [-1,1];
      gummi_e (P,G,3) light reaching the point if nothing absorbed it (cosine factor applied);
      gummi_t (P,G) thickness travelled inside closed objects from the light;
      spec_l (P,S,3) unit directions to point-like lights; spec_e (P,S,3) their irradiance;
      card arrays (see cards.py) passed through ``cards``.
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


# --------------------------------------------------------------------------- G-buffer

def gbuffer(scene: Scene, camera, H: int, W: int, ss: int = 1):
    """Rasterise the scene from a packet camera at (H*ss, W*ss).

    Returns dict of numpy arrays over covered samples: pix (P,) flat index into H*W,
    sub (P,) flat index into the supersampled image, pos (P,3), nrm (P,3) (facing the
    camera), obj (P,) object index, face (P,), bary (P,2); plus 'coverage' (H,W) in [0,1].
    """
    V, F, face_obj = merged(scene)
    N = np.concatenate([o.normals for o in scene.objects]).astype(np.float32)
    centre, radius = scene.bounding_sphere()
    cam_p = np.asarray(camera.position, np.float64)
    dist = float(np.linalg.norm(cam_p - centre))
    near = max(dist - radius * 1.05, radius * 1e-3, 1e-4)
    far = dist + radius * 1.05
    Hs, Ws = H * ss, W * ss
    view, proj = _camera.camera_matrices(camera.position, camera.look_at, camera.up, camera.fov_y_deg, Hs, Ws, near, far)
    clip = _camera.to_clip(V, view, proj)
    r = _raster.rasterize(jnp.asarray(clip), jnp.asarray(F), (Hs, Ws))
    tri = np.asarray(r.tri_id).reshape(-1)
    bary = np.asarray(r.bary).reshape(-1, 2)
    covered = np.nonzero(tri >= 0)[0]
    t = tri[covered]
    b = bary[covered].astype(np.float64)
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
    geo = face_normals(V, F)[t]
    geo = np.where(np.einsum("nc,nc->n", geo, nrm)[:, None] < 0, -geo, geo)
    iy, ix = np.divmod(covered, Ws)
    pix = (iy // ss) * W + (ix // ss)
    cov = np.bincount(pix, minlength=H * W).reshape(H, W) / float(ss * ss)
    return {"pix": pix.astype(np.int32), "sub": covered.astype(np.int32), "pos": pos.astype(np.float32),
            "nrm": nrm.astype(np.float32), "view": view_dir.astype(np.float32), "obj": face_obj[t].astype(np.int32),
            "face": t.astype(np.int32), "geo": geo.astype(np.float32), "bary": b.astype(np.float32), "coverage": cov.astype(np.float32)}


def _interp_vertex_attr(scene: Scene, g: dict, values_per_obj: list[np.ndarray | None], default: float) -> np.ndarray:
    """Interpolate a per-vertex scalar (one array per object, None = constant default) at the G-buffer."""
    vals = np.concatenate([v if v is not None else np.full(len(o.vertices), default, np.float32)
                           for o, v in zip(scene.objects, values_per_obj)]).astype(np.float32)
    _, F, _ = merged(scene)
    f = F[g["face"]]
    b = g["bary"]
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


def _textures(points_obj: np.ndarray, preset: Preset):
    """Cellular F1, fBm noise and browning pattern in [0,1] at object-space points (N,3)."""
    from . import textures as _tex

    v = preset.values
    zero = np.zeros(len(points_obj), np.float32)
    # a texture whose amounts are all 0 cannot change the picture: skip it (most presets)
    cell, noise, brown = zero, zero, zero
    if v["texture.cellular_color"] > 0 or v["texture.cellular_scatter"] > 0:
        cell = np.clip(np.asarray(_tex.cellular(points_obj / v["texture.cellular_scale"])[0], np.float32), 0, 1)
    if v["texture.noise_color"] > 0 or v["texture.noise_scatter"] > 0:
        noise = np.clip(np.asarray(_tex.fbm(points_obj / v["texture.noise_scale"]), np.float32) * 0.5 + 0.5, 0, 1)
    if v["browning.amount"] > 0:
        brown = np.asarray(_tex.fbm(points_obj / v["browning.scale"] + 17.3), np.float32)
        brown = np.clip((brown * 0.5 + 0.5 - 0.35) / 0.4, 0, 1)
    return cell, noise, brown


def _object_space(scene_obj, packet_obj, points: np.ndarray) -> np.ndarray:
    if packet_obj is None:
        return points
    m = np.linalg.inv(np.asarray(packet_obj.transform, np.float64))
    return (points @ m[:3, :3].T + m[:3, 3]).astype(np.float32)


def build_static(packet, scene: Scene, photo, presets: dict[str, Preset], settings: RenderSettings | str = "final",
                 scale: float = 1.0, max_distance: dict[str, float] | None = None) -> StaticPhoto:
    """Everything about ``photo`` that material parameters do not change (see StaticPhoto).

    ``presets`` maps slot -> Preset (non-fitted settings such as texture scales and primvar
    bindings are baked here). ``max_distance`` (slot -> packet units) sizes the scatter grid
    margin when a fit may grow the distance; default 2x the preset's distance.
    """
    from . import cards as _cards
    from . import gummi as _gummi
    from . import textures as _tex

    st = RenderSettings.named(settings)
    units = packet.units if packet is not None else scene.units
    slots, pre = _slot_presets(scene, presets, units)
    H = max(1, int(round(photo.height * scale)))
    W = max(1, int(round(photo.width * scale)))
    g = gbuffer(scene, photo.camera, H, W, st.ss)
    if len(g["pix"]) == 0:
        warn("no object is visible from this camera", key=f"{getattr(photo, 'key', '')}.camera")
    obj_slot = np.array([slots.index(o.slot) for o in scene.objects], np.int32)
    slot = obj_slot[g["obj"]]
    pobjs = list(packet.objects) if packet is not None else [None] * len(scene.objects)
    P = len(g["pix"])
    pos, nrm, geo = g["pos"], g["nrm"], g["geo"]

    # --- textures, primvars, jitter (object space so food patterns stick to the food)
    tex_cell = np.zeros(P, np.float32)
    tex_noise = np.zeros(P, np.float32)
    tex_brown = np.zeros(P, np.float32)
    for oi, o in enumerate(scene.objects):
        sel = g["obj"] == oi
        if np.any(sel):
            po = _object_space(o, pobjs[oi], pos[sel])
            tex_cell[sel], tex_noise[sel], tex_brown[sel] = _textures(po, pre[o.slot])
    pv_scatter = _interp_vertex_attr(scene, g, [o.primvars.get(pre[o.slot].primvars.get("scatter", ""), None)
                                                for o in scene.objects], 1.0)
    fleck = _interp_vertex_attr(scene, g, [o.primvars.get(pre[o.slot].primvars.get("softening_mask", ""), None)
                                           for o in scene.objects], 0.0)
    for k in ("scatter", "softening_mask"):
        for o in scene.objects:
            want = pre[o.slot].primvars.get(k)
            if want and want not in o.primvars:
                warn(f"primvar {want!r} not found on mesh (available: {', '.join(o.primvars) or 'none'}); using its default",
                     file=o.mesh_path, key=f"primvars.{k}")
    jit_tab = np.array([_tex.jitter_numbers(o.name) for o in scene.objects], np.float32).reshape(-1, 2)
    jitter = jit_tab[g["obj"]] if P else np.zeros((0, 2), np.float32)

    # --- dimples: a normal perturbation from fBm (rotten food's pitted surface)
    dim = np.array([pre[s].values["surface.dimple"] for s in slots], np.float32)[slot] if P else np.zeros(0)
    if np.any(dim > 0):
        nrm = _tex.dimple_normals(pos, nrm, dim, np.array([pre[s].values["surface.dimple_scale"] for s in slots])[slot])

    # --- direct light at the shaded points
    lights = list(photo.lights)
    # one shadowed irradiance per light, shared by the diffuse sum and the specular lobe
    e_light = [_irradiance(L, pos, nrm, scene, st.lights, geo_normals=geo) if P else np.zeros((0, 3), np.float32)
               for L in lights]
    e_diffuse = np.sum(e_light, axis=0).astype(np.float32) if lights else np.zeros((P, 3), np.float32)

    # --- specular lobe: point-like lights (their centres)
    spec_idx = [i for i, L in enumerate(lights) if L.kind in ("point", "distant", "rect", "sphere")]
    spec_lights = [lights[i] for i in spec_idx]
    S = len(spec_lights)
    spec_l = np.zeros((P, S, 3), np.float32)
    spec_e = np.zeros((P, S, 3), np.float32)
    for i, L in enumerate(spec_lights):
        if L.kind == "distant":
            d = -np.asarray(L.direction, np.float32)[None].repeat(P, 0)
        else:
            d = np.asarray(L.position, np.float32)[None] - pos
        spec_l[:, i] = d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-12)
        spec_e[:, i] = e_light[spec_idx[i]]

    # --- Gummi: thickness from each light's point of view
    gummi_lights = [L for L in lights if L.kind != "dome" and L.gummi > 0]
    G = len(gummi_lights)
    gummi_e = np.zeros((P, G, 3), np.float32)
    gummi_t = np.zeros((P, G), np.float32)
    closed = [o for o in scene.objects if o.closed]
    for i, L in enumerate(gummi_lights):
        if not P or not closed:
            continue
        tmap = _gummi.thickness_map_for_light(L, scene, res=st.gummi_res, layers=st.gummi_layers)
        # with normals, thickness_at biases by one texel toward the right side per point
        gummi_t[:, i] = _gummi.thickness_at(tmap, pos, blur=st.gummi_blur, normals=nrm)
        gummi_e[:, i] = _gummi.gummi_light(L, pos, nrm) * L.gummi
    for s in slots:
        if pre[s].values["gummi.amount"] > 0 or pre[s].values["scatter.amount"] > 0:
            for o in scene.objects:
                if o.slot == s and not o.closed:
                    warn(f"translucent slot {s!r} is bound to an open mesh; it only occludes (no thickness)",
                         file=o.mesh_path, key=f"objects.{o.name}.mesh")

    # --- reflection cards implied by lights, plus the packet's own cards
    cards = _cards.cards_for_photo(photo, packet.root if packet is not None else None)

    # --- scatter grids: one per slot unless the packet groups slots
    groups_spec: list[tuple[int, ...]] = []
    grouped = set()
    for grp in (packet.scatter_groups if packet is not None else ()):
        idx = tuple(slots.index(s) for s in grp if s in slots)
        if idx:
            groups_spec.append(idx)
            grouped |= set(idx)
    groups_spec += [(i,) for i in range(len(slots)) if i not in grouped]
    groups = []
    for gs in groups_spec:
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
            pr = pre[o.slot]
            cell, noise, _ = _textures(_object_space(o, pobjs[oi], p_), pr)
            samt.append((1 - pr.values["texture.cellular_scatter"] * cell) * (1 - pr.values["texture.noise_scatter"] * noise))
        pts, nms, ars, geos = np.concatenate(pts), np.concatenate(nms), np.concatenate(ars), np.concatenate(geos)
        e_sc = np.zeros((len(pts), 3), np.float32)
        e_so = np.zeros((len(pts), 3), np.float32)
        for L in lights:
            e = _irradiance(L, pts, nms, scene, st.lights, geo_normals=geos)
            e_sc += L.scatter * e
            e_so += e
        md = 0.0
        for si in gs:
            s = slots[si]
            v = pre[s].values
            want = (max_distance or {}).get(s, 2.0 * v["scatter.distance"])
            md = max(md, want, v["diffuse.softening_distance"] * 2)
        md = max(md, 1e-3 * float(np.linalg.norm(np.ptp(pts, axis=0))))
        geom = _scatter.prepare(pts, ars, pos[pix_sel], md, resolution=st.grid)
        # The layout is static (hashed) in the jitted pytree; its origin and voxel only matter when
        # the splat weights are built (done above), so keep only its shape there and pass the voxel
        # as an array (distances are divided by it in shade_points): one compile per grid shape.
        voxel = float(geom.layout.voxel)
        geom = dataclasses.replace(geom, layout=_scatter.GridLayout(origin=(0.0, 0.0, 0.0), voxel=1.0,
                                                                    shape=geom.layout.shape))
        groups.append(ScatterGroup(geom=geom, e_scatter=jnp.asarray(e_sc), e_soft=jnp.asarray(e_so),
                                   sample_slot=jnp.asarray(np.concatenate(sslot)),
                                   sample_amount=jnp.asarray(np.concatenate(samt).astype(np.float32)),
                                   pix=jnp.asarray(pix_sel), voxel=jnp.asarray(voxel, jnp.float32),
                                   slots=tuple(int(x) for x in gs)))

    f32 = lambda a: jnp.asarray(a, jnp.float32)  # noqa: E731
    return StaticPhoto(
        pix=jnp.asarray(g["pix"]), slot=jnp.asarray(slot), obj=jnp.asarray(g["obj"]), pos=f32(pos), nrm=f32(nrm),
        view=f32(g["view"]), e_diffuse=f32(e_diffuse), tex_cell=f32(tex_cell), tex_noise=f32(tex_noise),
        tex_brown=f32(tex_brown), fleck=f32(np.clip(fleck, 0, 1)), pv_scatter=f32(np.clip(pv_scatter, 0, None)),
        jitter=f32(jitter), gummi_e=f32(gummi_e), gummi_t=f32(gummi_t), spec_l=f32(spec_l), spec_e=f32(spec_e),
        cards=cards, groups=tuple(groups), height=H, width=W, ss=st.ss, slot_names=tuple(slots))


# --------------------------------------------------------------------------- shade

def stack_params(params_by_slot: dict[str, dict], slot_names: tuple[str, ...]) -> dict[str, jax.Array]:
    """slot -> {key: value} into key -> (S, ...) float32 arrays, in ``slot_names`` order."""
    return {p.key: jnp.stack([jnp.asarray(params_by_slot[s][p.key], jnp.float32) for s in slot_names]) for p in PARAMS}


TERMS = ("albedo", "diffuse", "scatter", "base", "gummi", "coated", "cards", "specular")


def shade_terms(params: dict[str, jax.Array], st: StaticPhoto) -> dict[str, jax.Array]:
    """Every term of the model at the shaded points, each (P,3) float32, keyed by ``TERMS``.

    Each term is one call of the function that owns it (textures.albedo, scatter.softened_diffuse,
    scatter.scatter_radiance, blend.smooth_max, gummi.gummi_radiance, cards.coat,
    cards.card_reflection, cards.specular); ``shade_points`` is ``coated + cards + specular``.
    tests/test_terms.py checks each against a direct call, so no copy can drift.
    """
    from . import cards as _cards
    from . import gummi as _gummi
    from . import textures as _tex

    sl = st.slot
    gp = lambda k: params[k][sl]  # noqa: E731  per-point parameter
    P = st.pos.shape[0]
    albedo = _tex.albedo(gp("diffuse.color"), st.tex_cell, gp("texture.cellular_color"), st.tex_noise,
                         gp("texture.noise_color"), st.tex_brown, gp("browning.amount"), gp("browning.color"),
                         st.jitter, gp("jitter.hue"), gp("jitter.value"))
    blurred, soft = _blurs(params, st)
    diffuse = _scatter.softened_diffuse(albedo, st.e_diffuse, soft, gp("diffuse.softening"), st.fleck)
    scatter = _scatter.scatter_radiance(gp("scatter.amount") * st.pv_scatter, blurred)
    base = _blend.smooth_max(diffuse, scatter, gp("scatter.blend")[:, None])
    gummi = jnp.zeros((P, 3), jnp.float32)
    if st.gummi_t.shape[1] > 0:   # a diffuse light of transmitted colour
        gummi = _gummi.gummi_radiance(albedo, gp("gummi.amount"), st.gummi_e, gp("gummi.falloff"), st.gummi_t)
    # the oily coat over base + Gummi: its base keeps (1 - F) however strong the coat
    coated = _cards.coat(st.cards, st.pos, st.nrm, st.view, base + gummi, gp("coat.strength"), gp("coat.softness"),
                         gp("coat.ior"))
    cards = _cards.card_reflection(st.cards, st.pos, st.nrm, st.view, gp("reflection.strength"),
                                   gp("reflection.softness"), gp("reflection.ior"))
    spec = jnp.zeros((P, 3), jnp.float32)
    if st.spec_l.shape[1] > 0:
        spec = _cards.specular(st.nrm, st.view, st.spec_l, st.spec_e, gp("specular.strength"), gp("specular.roughness"),
                               gp("reflection.ior"))
    return {"albedo": albedo, "diffuse": diffuse, "scatter": scatter, "base": base, "gummi": gummi,
            "coated": coated, "cards": cards, "specular": spec}


def _blurs(params: dict[str, jax.Array], st: StaticPhoto) -> tuple[jax.Array, jax.Array]:
    """(P,3) blurred scatter irradiance (post_tint applied, before amount/pi) and (P,3) softened
    irradiance (points outside every grid keep their direct irradiance), one grid at a time."""
    sl = st.slot
    P = st.pos.shape[0]
    scat = jnp.zeros((P, 3), jnp.float32)
    soft = st.e_diffuse
    for grp in st.groups:
        pre = params["scatter.pre_tint"][grp.sample_slot] * grp.sample_amount[:, None]
        e_in = grp.e_scatter * pre
        for si in grp.slots:
            # distances in voxels: the geometry's layout has voxel = 1 (see build_static)
            s_term = _scatter.scatter(grp.geom, e_in, params["scatter.distance"][si] / grp.voxel, jnp.ones(3),
                                      params["scatter.post_tint"][si])
            so_term = _scatter.scatter(grp.geom, grp.e_soft, params["diffuse.softening_distance"][si] / grp.voxel,
                                       jnp.ones(3), jnp.ones(3))
            mine = (sl[grp.pix] == si)[:, None]
            scat = scat.at[grp.pix].set(jnp.where(mine, s_term, scat[grp.pix]))
            soft = soft.at[grp.pix].set(jnp.where(mine, so_term, soft[grp.pix]))
    return scat, soft


def shade_points(params: dict[str, jax.Array], st: StaticPhoto) -> jax.Array:
    """Radiance (P,3) float32 at the shaded points. ``params``: key -> (S, ...) (see stack_params)."""
    t = shade_terms(params, st)
    return t["coated"] + t["cards"] + t["specular"]


def resolve(points_rgb: jax.Array, st: StaticPhoto) -> jax.Array:
    """Box-filter shaded supersamples into the (H, W, 3) image (background 0)."""
    img = jax.ops.segment_sum(points_rgb, st.pix, num_segments=st.height * st.width)
    return (img / float(st.ss * st.ss)).reshape(st.height, st.width, 3)


def shade(params: dict[str, jax.Array], st: StaticPhoto) -> jax.Array:
    """(H, W, 3) float32 scene-linear Rec.709 image of the photo."""
    return resolve(shade_points(params, st), st)


shade_jit = eqx.filter_jit(shade)


def preset_params(presets: dict[str, Preset], st: StaticPhoto, units: str) -> dict[str, jax.Array]:
    """Stacked JAX parameters for ``shade`` from bound presets (lengths in packet ``units``)."""
    return stack_params({s: to_params(presets[s], units) for s in st.slot_names}, st.slot_names)


def coverage(st: StaticPhoto) -> np.ndarray:
    """(H, W) float32 fraction of each pixel covered by food."""
    c = np.bincount(np.asarray(st.pix), minlength=st.height * st.width) / float(st.ss * st.ss)
    return c.reshape(st.height, st.width).astype(np.float32)

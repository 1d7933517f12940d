"""Direct irradiance from packet lights, with shadows (static: geometry and lights only;
lighting chapter section 2, "Quality of Light": soft area lights and their shadows).

Light meanings follow the packet spec's lights table; the emitted value is color * intensity:
    point    radiant intensity I      E = I max(0, n.l) / d^2
    distant  irradiance E0            E = E0 max(0, -n.direction)
    rect     face radiance L          E = L * (Lambert polygon form factor * pi), one-sided
    sphere   surface radiance L       E = L * exact sphere-to-tilted-patch illuminance
    dome     sky radiance L           E = pi L (unoccluded), times cosine-weighted visibility
    projector (packet [[photos.projectors]], not a kind of [[photos.lights]]) slide texel T:
             E = pi L T(u, v) max(0, n.(o - p)) / z^3 inside its frustum (projector_irradiance)
Shadows come from lookdev.shadows (depth maps rendered with lookdev.raster, PCF filtered);
area lights use shadow maps at several stratified points on the light (soft shadows), the
dome uses orthographic maps from many directions (ambient occlusion). A Lambertian surface
of albedo a then has radiance a / pi * E.

Public API
    Quality(shadow_res, area_samples, dome_dirs, dome_res, pcf) ; Quality.draft() / .final()
    irradiance(light, points (N,3), normals (N,3), scene, quality=None, geo_normals=None) -> (N,3) f32
    unshadowed_irradiance(light, points, normals) -> (N,3) f32
    visibility(light, points, normals, scene, quality=None, geo_normals=None) -> (N,) f32
    infer_geo_normals(scene, points, normals) -> (N,3) normals of the triangles under the points
    light_shadows(light, scene, quality) -> cached shadow maps for one light
    rect_corners(light) -> (4,3) ; rect_form_irradiance(points, normals, corners) -> (N,) E/L
    sphere_form_irradiance(points, normals, centre, radius) -> (N,) E/L
    dome_directions(k) -> (k,3) unit, near-uniform on the sphere (Fibonacci)
    projector_irradiance(projector, points, normals) -> (N,3) f64 ; projector_uv(projector, points)
    projector_image(projector) -> (h,w,3) f32 linear ; bilinear(img, u, v, xp=np) -> (N,C)
"""
from __future__ import annotations

import functools
import hashlib
from dataclasses import dataclass

import numpy as np

from . import camera as _camera
from . import shadows as _sh
from lookdev.io.errors import LookdevError
from lookdev.geometry.scene import Scene, merged


@dataclass(frozen=True)
class Quality:
    """Static lighting quality. shadow_res: texels per side of point/rect/sphere/distant maps;
    area_samples: shadow maps per rect/sphere light; dome_dirs: AO directions over the sphere;
    dome_res: texels per side of each dome map; pcf: PCF taps per axis."""
    shadow_res: int = 384
    area_samples: int = 12
    dome_dirs: int = 64
    dome_res: int = 128
    pcf: int = 3

    @classmethod
    def draft(cls) -> "Quality":
        return cls(shadow_res=256, area_samples=8, dome_dirs=48, dome_res=96, pcf=3)

    @classmethod
    def final(cls) -> "Quality":
        """The lighting of the "final" quality (shading.settings): the defaults. (An older, unused
        512-texel "final" here meant a second thing by the same name.)"""
        return cls()


def _quality(q) -> Quality:
    if q is None:
        return Quality()
    if isinstance(q, str):
        if q in ("draft", "final", "default"):
            return Quality.draft() if q == "draft" else Quality.final()
        raise LookdevError(f"unknown lighting quality {q!r} (draft | default | final)", key="quality")
    return q


# ----------------------------------------------------------------------------- light geometry

def _vec(light, name, default=None):
    v = getattr(light, name, None)
    if v is None:
        if default is None:
            raise LookdevError(f"{light.kind} light needs '{name}'", key=f"lights.{name}")
        return np.asarray(default, np.float64)
    return np.asarray(v, np.float64)


def emitted(light) -> np.ndarray:
    """(3,) f64 color * intensity."""
    return np.asarray(light.color, np.float64).reshape(3) * float(light.intensity)


def _unit(v):
    v = np.asarray(v, np.float64)
    return v / np.linalg.norm(v)


def _direction(light) -> np.ndarray:
    """distant: unit vector from the light towards the scene."""
    d = getattr(light, "direction", None)
    if d is None and getattr(light, "position", None) is not None and getattr(light, "look_at", None) is not None:
        d = np.subtract(light.look_at, light.position)
    if d is None:
        raise LookdevError("distant light needs 'direction'", key="lights.direction")
    return _unit(d)


def rect_frame(light):
    """centre (3,), normal (3,) (towards look_at), right (3,), up (3,) unit, half width, half height."""
    c = _vec(light, "position")
    n = _unit(_vec(light, "look_at") - c)
    up = _vec(light, "up", (0.0, 1.0, 0.0))
    r = np.cross(n, up)
    if np.linalg.norm(r) < 1e-12:
        raise LookdevError("rect light up is parallel to its facing direction", key="lights.up")
    r = _unit(r)
    u = np.cross(r, n)
    size = np.asarray(light.size, np.float64).reshape(-1)
    return c, n, r, u, 0.5 * float(size[0]), 0.5 * float(size[1] if len(size) > 1 else size[0])


def rect_corners(light) -> np.ndarray:
    c, _, r, u, hw, hh = rect_frame(light)
    return np.stack([c - hw * r - hh * u, c + hw * r - hh * u, c + hw * r + hh * u, c - hw * r + hh * u])


def _sphere_radius(light) -> float:
    size = getattr(light, "size", None)
    if size is None:
        raise LookdevError("sphere light needs size = [radius]", key="lights.size")
    return float(np.asarray(size, np.float64).reshape(-1)[0])


# ----------------------------------------------------------------------------- unoccluded formulas

def rect_form_irradiance(points: np.ndarray, normals: np.ndarray, corners: np.ndarray,
                         emit_normal: np.ndarray | None = None) -> np.ndarray:
    """Irradiance per unit radiance (N,) f64 from a planar convex polygon (K,3) (Lambert's formula):
        E/L = 1/2 |sum_i gamma_i n.(R_i x R_{i+1}) / |R_i x R_{i+1}||
    after clipping the polygon against the receiver's tangent plane (part below the horizon).
    With emit_normal, only points in front of the emitting face (emit_normal points away
    from the face into the lit half-space) receive light.
    """
    p = np.asarray(points, np.float64)
    n = np.asarray(normals, np.float64)
    C = np.asarray(corners, np.float64)
    K = len(C)
    Rv = C[None, :, :] - p[:, None, :]                               # (N,K,3)
    h = np.einsum("nkc,nc->nk", Rv, n)
    cand, valid = [], []
    for i in range(K):                                              # Sutherland-Hodgman, one plane
        a, b = Rv[:, i], Rv[:, (i + 1) % K]
        ha, hb = h[:, i], h[:, (i + 1) % K]
        ina, inb = ha >= 0, hb >= 0
        cand.append(a)
        valid.append(ina)
        den = ha - hb
        tt = np.where(np.abs(den) > 0, ha / np.where(np.abs(den) > 0, den, 1.0), 0.0)
        cand.append(a + (b - a) * tt[:, None])
        valid.append(ina != inb)
    P = np.stack(cand, 1)                                           # (N,2K,3)
    Vm = np.stack(valid, 1)
    order = np.argsort(~Vm, axis=1, kind="stable")                  # valid first, order kept
    P = np.take_along_axis(P, order[:, :, None], 1)
    k = Vm.sum(1)
    M = P.shape[1]
    idx = np.arange(M)[None, :]
    nxt = np.where(idx + 1 < k[:, None], idx + 1, 0)
    Q = np.take_along_axis(P, nxt[:, :, None], 1)
    cr = np.cross(P, Q)
    crn = np.linalg.norm(cr, axis=2)
    dot = np.einsum("nmc,nmc->nm", P, Q)
    gamma = np.arctan2(crn, dot)
    term = np.where(crn > 1e-300, gamma * np.einsum("nmc,nc->nm", cr, n) / np.maximum(crn, 1e-300), 0.0)
    term = np.where(idx < k[:, None], term, 0.0)
    e = 0.5 * np.abs(term.sum(1))
    e = np.where(k >= 3, e, 0.0)
    if emit_normal is not None:
        front = (p - C.mean(0)) @ np.asarray(emit_normal, np.float64) > 0
        e = np.where(front, e, 0.0)
    return e


def sphere_form_irradiance(points: np.ndarray, normals: np.ndarray, centre, radius: float) -> np.ndarray:
    """Irradiance per unit radiance (N,) f64 of a uniform spherical emitter, exact including the
    horizon-straddling case (Snyder's sphere-to-tilted-patch form factor, as in Lagarde & de
    Rousiers 2014, 'Moving Frostbite to PBR', illuminanceSphereOrDisk). pi (r/d)^2 cos(theta)
    when the sphere is fully above the horizon. Points inside the sphere get pi (half the
    full-sphere cosine integral)."""
    p = np.asarray(points, np.float64)
    n = np.asarray(normals, np.float64)
    Lv = np.asarray(centre, np.float64)[None] - p
    d = np.linalg.norm(Lv, axis=1)
    inside = d <= radius
    ds = np.maximum(d, 1e-300)
    cos_t = np.clip(np.einsum("nc,nc->n", Lv, n) / ds, -1.0, 1.0)
    sin2s = np.clip((radius / np.maximum(ds, radius)) ** 2, 0.0, 1.0)
    full = np.pi * sin2s * np.maximum(cos_t, 0.0)
    sin_t = np.sqrt(np.maximum(1.0 - cos_t ** 2, 1e-300))
    x = np.sqrt(np.maximum(1.0 / np.maximum(sin2s, 1e-300) - 1.0, 0.0))
    y = np.clip(-x * cos_t / sin_t, -1.0, 1.0)
    sty = sin_t * np.sqrt(np.maximum(1.0 - y * y, 0.0))
    part = (cos_t * np.arccos(y) - x * sty) * sin2s + np.arctan2(sty, x)
    e = np.where(cos_t ** 2 > sin2s, full, part)
    e = np.maximum(e, 0.0)
    return np.where(inside, np.pi, e)


def bilinear(img, u, v, xp=np):
    """Bilinear lookup of img (H,W,C) at texture coordinates u, v (N,) -> (N,C).

    u runs left to right over the columns, v top to bottom over the rows; texel (i, j) has its
    centre at ((j + 0.5) / W, (i + 0.5) / H) and lookups outside the centres clamp to the
    edge texels (Mitsuba's bitmap texture with wrap_mode "clamp", filter "bilinear").
    xp: numpy (static light, float64 in, float64 out) or jax.numpy (cards, traced)."""
    H, W = img.shape[:2]
    x = xp.clip(u * W - 0.5, 0.0, W - 1.0)
    y = xp.clip(v * H - 0.5, 0.0, H - 1.0)
    x0 = xp.floor(x).astype(xp.int32)
    y0 = xp.floor(y).astype(xp.int32)
    x1 = xp.minimum(x0 + 1, W - 1)
    y1 = xp.minimum(y0 + 1, H - 1)
    fx = (x - x0)[:, None]
    fy = (y - y0)[:, None]
    return ((img[y0, x0] * (1 - fx) + img[y0, x1] * fx) * (1 - fy)
            + (img[y1, x0] * (1 - fx) + img[y1, x1] * fx) * fy)


def projector_frame(light):
    """(rot (3,3) f64 rows right, up, -forward: world -> projector axes; origin (3,); tan_x,
    tan_y half-angle tangents). tan_y = tan(fov_y_deg / 2); tan_x = tan_y * w / h of the image,
    so texels are square on the image plane (Mitsuba's perspective / projector frustum)."""
    o = np.asarray(light.position, np.float64)
    r, v, f, _ = _camera._basis(o, light.look_at, light.up, np, dtype=np.float64)
    h, w = light.image_size
    tan_y = float(np.tan(np.radians(0.5 * float(light.fov_y_deg))))
    return np.stack([r, v, -f]), o, tan_y * w / h, tan_y


def projector_uv(light, points: np.ndarray):
    """Where world points (N,3) fall on the projector's slide: u (N,) left to right, v (N,) top
    to bottom (both in [0, 1] on the image; image row 0 is the top of the slide as seen from
    behind the projector, looking along look_at with ``up`` up), z (N,) depth along the
    projector's axis (> 0 in front), inside (N,) bool (in front and within the frustum)."""
    rot, o, tan_x, tan_y = projector_frame(light)
    q = (np.asarray(points, np.float64).reshape(-1, 3) - o) @ rot.T
    z = -q[:, 2]
    front = z > 0
    zs = np.where(front, z, 1.0)                                  # safe division behind the pinhole
    u = 0.5 * (1.0 + q[:, 0] / (zs * tan_x))
    v = 0.5 * (1.0 - q[:, 1] / (zs * tan_y))
    inside = front & (u >= 0) & (u <= 1) & (v >= 0) & (v <= 1)
    return u, v, z, inside


@functools.lru_cache(maxsize=16)
def _read_slide(path: str, colorspace: str, mtime_ns: int, size: int) -> np.ndarray:
    # keyed by the file's mtime and size: an edited slide is read again, an unchanged one once
    from lookdev.io.images import read_image, to_lin_rec709, to_rgb

    img = to_lin_rec709(to_rgb(read_image(path, key="projectors.image")), colorspace)
    img = np.asarray(img, np.float32)
    if not np.all(np.isfinite(img)):
        raise LookdevError("projector image has NaN or infinite texels", file=path, key="projectors.image")
    img.setflags(write=False)
    return img


def projector_image(light) -> np.ndarray:
    """The slide (h,w,3) f32 in linear Rec.709 (``colorspace`` decoded), values otherwise as stored."""
    import os

    st = os.stat(light.image)
    return _read_slide(str(light.image), getattr(light, "colorspace", "lin_rec709"), st.st_mtime_ns, st.st_size)


def projector_irradiance(light, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Unoccluded irradiance (N,3) f64 of a slide projector (colour * intensity included).

    A pinhole at o = position whose slide lies on the virtual image plane one packet unit in
    front of it (z = 1 along the axis; fov_y_deg spans it vertically, the image aspect
    horizontally). Its emitted value L = color * intensity * T(u, v), T the slide texel
    (bilinear, linear RGB), is defined so that a surface ON that plane facing the pinhole gets
    E = pi L: the irradiance a rect light of radiance L gives when it fills the hemisphere, so a
    white Lambertian card there reads L (the issue's "rect light's radiance per texel"). As a
    radiant intensity that is I = pi L / cos^3(theta) (theta off the axis; a texel's solid
    angle shrinks as cos^3), hence at a point p, distance d = z / cos(theta), normal n:
        E = I max(0, n.(o - p)/d) / d^2 = pi L max(0, n.(o - p)) / z^3
    (z^-2 on a plane facing the projector: a constant slide lights such a plane evenly).
    This is Mitsuba 3's ``projector`` emitter (src/emitters/projector.cpp, sample_direction:
    pi * scale * irradiance / (z_local^2 cos)) with ``irradiance`` = color * T, ``scale`` =
    intensity, ``fov`` = fov_y_deg with ``fov_axis`` "y" (lookdev.extras.mitsuba_bridge).
    Outside the frustum and behind the pinhole E = 0.
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    u, v, z, inside = projector_uv(light, p)
    out = np.zeros((len(p), 3))
    if np.any(inside):
        pi_, zi = p[inside], z[inside]
        cos_n = np.maximum(np.einsum("nc,nc->n", np.asarray(light.position, np.float64)[None] - pi_, n[inside]), 0.0)
        tex = bilinear(projector_image(light).astype(np.float64), u[inside], v[inside])
        out[inside] = np.pi * tex * (cos_n / zi ** 3)[:, None]
    return out * emitted(light)[None]


def unshadowed_irradiance(light, points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Direct irradiance (N,3) f32 without occlusion (colour * intensity included)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    kind = light.kind
    if kind == "projector":                       # the slide colours it per point: (N,3) already
        return projector_irradiance(light, p, n).astype(np.float32)
    if kind == "point":
        Lv = _vec(light, "position")[None] - p
        d2 = np.maximum(np.einsum("nc,nc->n", Lv, Lv), 1e-300)
        e = np.maximum(np.einsum("nc,nc->n", Lv, n), 0.0) / (d2 * np.sqrt(d2))
    elif kind == "distant":
        e = np.maximum(-(n @ _direction(light)), 0.0)
    elif kind == "rect":
        _, fn, _, _, _, _ = rect_frame(light)
        e = rect_form_irradiance(p, n, rect_corners(light), emit_normal=fn)
    elif kind == "sphere":
        e = sphere_form_irradiance(p, n, _vec(light, "position"), _sphere_radius(light))
    elif kind == "dome":
        e = np.full(len(p), np.pi)
    else:
        raise LookdevError(f"unknown light kind {kind!r}", key="lights.kind")
    return (e[:, None] * emitted(light)[None]).astype(np.float32)


# ----------------------------------------------------------------------------- light samples

def _grid(n: int, aspect: float) -> tuple[int, int]:
    """nx * ny ~= n cells with nx / ny ~= aspect."""
    nx = max(1, int(round(np.sqrt(n * aspect))))
    ny = max(1, int(round(n / nx)))
    return nx, ny


def rect_samples(light, n: int) -> np.ndarray:
    """(S,3) stratified points (cell centres) on a rect light."""
    c, _, r, u, hw, hh = rect_frame(light)
    nx, ny = _grid(n, hw / hh)
    sx = ((np.arange(nx) + 0.5) / nx * 2 - 1) * hw
    sy = ((np.arange(ny) + 0.5) / ny * 2 - 1) * hh
    X, Y = np.meshgrid(sx, sy)
    return c[None] + X.reshape(-1, 1) * r[None] + Y.reshape(-1, 1) * u[None]


def _disk(n: int) -> np.ndarray:
    """(n,2) Fibonacci points in the unit disk (equal area, deterministic)."""
    if n == 1:
        return np.zeros((1, 2))
    k = np.arange(n) + 0.5
    rr = np.sqrt(k / n)
    th = k * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([rr * np.cos(th), rr * np.sin(th)], 1)


def sphere_samples(light, n: int, towards: np.ndarray) -> np.ndarray:
    """(S,3) points on the sphere light's silhouette disk as seen from `towards` (scene centre)."""
    c = _vec(light, "position")
    rad = _sphere_radius(light)
    ax = np.asarray(towards, np.float64) - c
    ax = _unit(ax) if np.linalg.norm(ax) > 0 else np.array([0.0, 0.0, 1.0])
    t1 = np.cross(ax, [0.0, 1.0, 0.0] if abs(ax[1]) < 0.9 else [1.0, 0.0, 0.0])
    t1 = _unit(t1)
    t2 = np.cross(ax, t1)
    dsk = _disk(n) * rad
    return c[None] + dsk[:, :1] * t1[None] + dsk[:, 1:] * t2[None]


def dome_directions(k: int) -> np.ndarray:
    """(k,3) unit directions, near-uniform on the sphere (Fibonacci lattice), deterministic."""
    i = np.arange(k) + 0.5
    z = 1.0 - 2.0 * i / k
    rr = np.sqrt(np.maximum(1.0 - z * z, 0.0))
    ph = i * np.pi * (3.0 - np.sqrt(5.0))
    return np.stack([rr * np.cos(ph), z, rr * np.sin(ph)], 1)   # y is one of the axes; fine for any up


# ----------------------------------------------------------------------------- shadow cache

@dataclass
class LightShadows:
    """Shadow maps of one light. kind; samples (S,3) light points (rect/sphere) or dome
    directions (K,3) towards the sky; maps: list of ShadowMap / PointShadow."""
    kind: str
    samples: np.ndarray | None
    maps: list


def _light_key(light):
    vals = []
    for a in ("kind", "position", "look_at", "up", "size", "direction"):
        v = getattr(light, a, None)
        vals.append(None if v is None else tuple(np.asarray(v, np.float64).reshape(-1).tolist())
                    if not isinstance(v, str) else v)
    return tuple(vals)


FOCUS_RATIO = 0.5   # food box diagonal below this share of the scene's: add food-fitted maps
FOCUS_PAD = 0.15    # the focus box grows by this share of its diagonal (shadows cast nearby)


def focus_box(scene: Scene) -> np.ndarray | None:
    """(2,3) box around the closed (food) objects, padded, when the scene is much bigger (an
    open board): shadow maps fitted to the whole scene would give the food a few texels
    (measured: a 400 mm board left 2.2 mm texels on 20 mm food at draft quality). None else."""
    food = [o for o in scene.objects if o.closed]
    if not food or len(food) == len(scene.objects):
        return None
    Vf = np.concatenate([o.vertices for o in food]).astype(np.float64)
    lo, hi = Vf.min(0), Vf.max(0)
    slo, shi = np.asarray(scene.bounds, np.float64)
    diag = float(np.linalg.norm(hi - lo))
    if diag >= FOCUS_RATIO * float(np.linalg.norm(shi - slo)):
        return None
    pad = FOCUS_PAD * diag
    return np.stack([np.maximum(lo - pad, slo), np.minimum(hi + pad, shi)])


def light_shadows(light, scene: Scene, quality=None) -> LightShadows:
    """Render (or fetch from a small cache) the shadow maps one light needs."""
    q = _quality(quality)
    key = ("shadows", _light_key(light), q, FOCUS_RATIO, FOCUS_PAD)
    hit = scene.cache.get(key)
    if hit is not None:
        return hit
    V, F, _ = merged(scene)
    bounds = scene.bounds
    focus = focus_box(scene)
    kind = light.kind

    def point(eye):
        m = _sh.point_shadow(eye, V, F, bounds, q.shadow_res, q.pcf)
        near = None if focus is None else _sh.point_shadow(eye, V, F, bounds, q.shadow_res, q.pcf, focus=focus)
        return m if near is None else _sh.Focused(m, near, focus)

    def ortho(direction, res):
        m = _sh.directional_shadow(direction, V, F, bounds, res)
        return m if focus is None else _sh.Focused(m, _sh.directional_shadow(direction, V, F, bounds, res,
                                                                              focus=focus), focus)

    if kind in ("point", "projector"):        # a projector shadows like a point light at its pinhole
        ls = LightShadows(kind, None, [point(_vec(light, "position"))])
    elif kind == "distant":
        ls = LightShadows(kind, None, [ortho(_direction(light), q.shadow_res)])
    elif kind in ("rect", "sphere"):
        if kind == "rect":
            S = rect_samples(light, q.area_samples)
        else:
            centre = 0.5 * (np.asarray(bounds[0], np.float64) + np.asarray(bounds[1], np.float64))
            S = sphere_samples(light, q.area_samples, centre)
        ls = LightShadows(kind, S, [point(s) for s in S])
    elif kind == "dome":
        D = dome_directions(q.dome_dirs)
        ls = LightShadows(kind, D, [ortho(-d, q.dome_res) for d in D])
    else:
        raise LookdevError(f"unknown light kind {kind!r}", key="lights.kind")
    scene.cache.put(key, ls)
    return ls


def clear_cache(scene: Scene | None = None) -> None:
    """Forget ``scene``'s shadow maps. The maps live on their Scene (scene.cache), so there is
    no process-wide cache: without a scene this does nothing."""
    if scene is not None:
        scene.cache.clear()


# ----------------------------------------------------------------------------- shadowed irradiance

def visibility(light, points: np.ndarray, normals: np.ndarray, scene: Scene, quality=None,
               geo_normals: np.ndarray | None = None) -> np.ndarray:
    """Fraction (N,) f32 of the light's unoccluded irradiance that reaches each point.

    normals (shading normals) weight the samples; geo_normals (N,3), the normals of the
    triangles the points lie on, give the receiver plane for the shadow-map depth test
    (default: normals). Pass them for coarse meshes, where smooth normals would self-shadow.

    Area lights and the dome weight each sample's shadow test by its share of the
    unoccluded irradiance (cosines and distance), so the product with the exact
    unoccluded irradiance stays exact where nothing occludes.
    """
    q = _quality(quality)
    p = np.asarray(points, np.float64).reshape(-1, 3)
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    g = n if geo_normals is None else np.asarray(geo_normals, np.float64).reshape(-1, 3)
    ls = light_shadows(light, scene, q)
    pcf = q.pcf
    if ls.kind in ("point", "distant", "projector"):
        return _sh.visibility_one(ls.maps[0], p, g, pcf)
    if ls.kind == "dome":
        c = np.maximum(n @ ls.samples.T, 0.0)                  # (N,K) cosine weights
        return _weighted(ls.maps, c, p, g, max(pcf - 1, 1), mean_fallback=False)
    # rect / sphere: weight per light sample = cos at receiver * cos at light / d^2
    S = ls.samples
    W = np.zeros((len(p), len(S)))
    if ls.kind == "rect":
        _, ln, _, _, _, _ = rect_frame(light)
    for s_i, s in enumerate(S):
        v = s[None] - p
        d2 = np.maximum(np.einsum("nc,nc->n", v, v), 1e-300)
        w = np.maximum(np.einsum("nc,nc->n", v, n), 0.0) / d2
        if ls.kind == "rect":
            w = w * np.maximum(-(v @ ln), 0.0) / d2
        W[:, s_i] = w
    return _weighted(ls.maps, W, p, g, pcf, mean_fallback=True)


def _weighted(maps, W: np.ndarray, p: np.ndarray, g: np.ndarray, pcf: int, mean_fallback: bool) -> np.ndarray:
    """(N,) f32 sum_k W[:, k] vis_k / sum_k W[:, k] over the sample maps (W (N,K) >= 0), all
    maps in one batched lookup (shadows.visibility_batch). Where every weight is 0: the mean
    over the maps with ``mean_fallback`` (an area light only a sliver of which is above the
    horizon), else 1."""
    tot = W.sum(1)
    tests = [(m, np.nonzero(W[:, k] > 0)[0]) for k, m in enumerate(maps)]
    everywhere = np.arange(len(p))
    fallback = mean_fallback and bool(np.any(tot <= 0))
    if fallback:
        tests += [(m, everywhere) for m in maps]
    vis = _sh.visibility_batch(tests, p, g, pcf)
    acc = np.zeros(len(p))
    for k in range(len(maps)):
        sel = tests[k][1]
        acc[sel] += W[sel, k] * vis[k]
    fb = np.mean(vis[len(maps):], axis=0) if fallback else 1.0
    return np.where(tot > 0, acc / np.maximum(tot, 1e-300), fb).astype(np.float32)


def irradiance(light, points: np.ndarray, normals: np.ndarray, scene: Scene, quality=None,
               geo_normals: np.ndarray | None = None) -> np.ndarray:
    """Direct irradiance (N,3) f32 at world points with unit normals, incl. color * intensity
    and shadows (objects shadow each other and themselves). Static: numpy, not differentiable.

    light: packet.Light-like (kind, color, intensity, position, look_at, up, size, direction);
    extra keys (scatter, gummi, extras) are ignored here. quality: Quality | 'draft' | 'final'.
    geo_normals: optional (N,3) normals of the triangles under the points (see visibility);
    when omitted they are found by a nearest-triangle search (infer_geo_normals).
    """
    p = np.asarray(points, np.float64).reshape(-1, 3)
    n = np.asarray(normals, np.float64).reshape(-1, 3)
    out = np.zeros((len(p), 3), np.float32)
    if len(p) == 0 or float(np.max(np.abs(emitted(light)))) == 0.0:
        return out
    if geo_normals is None:
        geo_normals = infer_geo_normals(scene, p, n)
    g = np.asarray(geo_normals, np.float64).reshape(-1, 3)
    q = _quality(quality)
    for a in range(0, len(p), _CHUNK):             # bounded temporaries for megapixel G-buffers
        pc, nc, gc = p[a:a + _CHUNK], n[a:a + _CHUNK], g[a:a + _CHUNK]
        e0 = unshadowed_irradiance(light, pc, nc)
        lit = np.any(e0 > 0, axis=1)
        if np.any(lit):
            vis = visibility(light, pc[lit], nc[lit], scene, q, geo_normals=gc[lit])
            out[a:a + _CHUNK][lit] = e0[lit] * vis[:, None]
    return out


_CHUNK = 32768
_GEO_CACHE: dict = {}


def infer_geo_normals(scene: Scene, points: np.ndarray, normals: np.ndarray, k: int = 16) -> np.ndarray:
    """(N,3) f64 geometric normals of the scene triangles the points lie on.

    Candidates are the k triangles with the nearest centroids (scipy cKDTree); the one whose
    plane is closest with the point inside it wins. Points on no triangle (off the surface)
    keep their shading normal. Why: shadow-map receiver planes must follow the flat facets
    that the shadow map rendered, not the smooth normals, or coarse meshes self-shadow.
    """
    from scipy.spatial import cKDTree

    hit = _GEO_CACHE.get(id(scene))
    if hit is None or hit[0] is not scene:
        V, F, _ = merged(scene)
        v = V.astype(np.float64)
        a, b, c = v[F[:, 0]], v[F[:, 1]], v[F[:, 2]]
        fn = np.cross(b - a, c - a)
        ln = np.linalg.norm(fn, axis=1, keepdims=True)
        fn = np.where(ln > 1e-30, fn / np.maximum(ln, 1e-30), 0.0)
        tree = cKDTree((a + b + c) / 3.0)
        lo, hi = np.asarray(scene.bounds, np.float64)
        tol = 1e-4 * max(float(np.linalg.norm(hi - lo)), 1e-9)
        hit = (scene, tree, a, b, c, fn, tol, {})
        if len(_GEO_CACHE) > 8:
            _GEO_CACHE.clear()
        _GEO_CACHE[id(scene)] = hit
    _, tree, a, b, c, fn, tol = hit[:7]
    p = np.asarray(points, np.float64)
    # irradiance() is called once per light with the same points: remember recent answers
    key = (id(scene), hashlib.sha1(np.ascontiguousarray(p).tobytes()).hexdigest(),
           hashlib.sha1(np.ascontiguousarray(normals, np.float64).tobytes()).hexdigest())
    memo = hit[7] if len(hit) > 7 else None
    if memo is not None and key in memo:
        return memo[key]
    g = _infer(p, normals, tree, a, b, c, fn, tol, k)
    if memo is not None:
        if len(memo) >= 4:
            memo.pop(next(iter(memo)))
        memo[key] = g
    return g


def _infer(p, normals, tree, a, b, c, fn, tol, k):
    g = np.asarray(normals, np.float64).copy()
    todo = np.arange(len(p))
    for kk in (6, k, 64):                        # few candidates first, more for the misses
        kk = min(kk, len(a))
        if len(todo) == 0:
            break
        found, gi = _best_face(p[todo], tree, a, b, c, fn, tol, kk)
        g[todo[found]] = gi[found]
        todo = todo[~found]
        if kk == len(a):
            break
    return g


def _best_face(p, tree, a, b, c, fn, tol, kk):
    _, idx = tree.query(p, k=kk)
    idx = idx.reshape(len(p), kk)
    A, Nf = a[idx], fn[idx]                                        # (N,k,3)
    P = p[:, None, :]
    dist = np.abs(np.einsum("nkc,nkc->nk", P - A, Nf))
    # barycentrics of the point's projection (Ericson's method)
    v0, v1, v2 = b[idx] - A, c[idx] - A, P - A
    d00 = np.einsum("nkc,nkc->nk", v0, v0)
    d01 = np.einsum("nkc,nkc->nk", v0, v1)
    d11 = np.einsum("nkc,nkc->nk", v1, v1)
    d20 = np.einsum("nkc,nkc->nk", v2, v0)
    d21 = np.einsum("nkc,nkc->nk", v2, v1)
    den = d00 * d11 - d01 * d01
    ok = den > 1e-30
    den = np.where(ok, den, 1.0)
    bv = (d11 * d20 - d01 * d21) / den
    bw = (d00 * d21 - d01 * d20) / den
    bu = 1.0 - bv - bw
    inside = ok & (np.minimum(np.minimum(bu, bv), bw) > -1e-4)
    score = np.where(inside, dist, np.inf)
    best = np.argmin(score, axis=1)
    r = np.arange(len(p))
    return score[r, best] < tol, Nf[r, best]

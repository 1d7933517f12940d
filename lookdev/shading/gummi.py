"""Gummi light: directional transmission through food (lighting chapter, section 3.2).

Thickness maps are PRMan's ``deepprevdisttotal`` deep shadow maps: per texel of a light's
map, the accumulated distance travelled INSIDE closed objects from the near plane up to
each depth (Figure 1: 0 at P1, P2-P1 at P2, still P2-P1 at P3, (P2-P1)+(P4-P3) at P4...).
Several objects along one ray add up.

Static part (numpy, built once per photo): depth-peeled layers -> ``ThicknessMap`` ->
``thickness_at`` per shaded point. Differentiable part (JAX): ``attenuation`` (the seed's
``clamp(exp(-gummiFalloff * thickness), 0, 1)`` per channel) and ``gummi_irradiance``.

Depths here are distances along the map's view direction from its near plane (length
units), not NDC: ``LightFrame.ndc_to_distance`` converts the rasterizer's orthographic NDC z.

How the light direction enters (our choice; the seed's light has no position or direction
and all directional information comes from the map): Gummi appears to the surface as a
diffuse light of irradiance ``color * amount * attenuation * (1 - n.l) / 2`` with l the
unit vector from the surface toward the map's light. The cosine-like factor is 0 on a face
looking straight at the light (which the ordinary key light already lights, so the lit face
is not counted twice, and where thickness is ~0 so attenuation would be 1), 1/2 at the
terminator and 1 on the far side, where transmitted light leaves the object.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from ..io.errors import LookdevError

_FAR = np.float32(1e30)  # stands in for +inf (no layer) so differences stay finite


@dataclasses.dataclass(frozen=True)
class ThicknessMap:
    """Deep thickness map. depth (K,H,W) f32: layer distances along each texel's ray, sorted
    near to far, _FAR where a ray has fewer layers; inside (K,H,W) f32: 1 where the ray is
    inside material just after layer k, else 0. Row 0 = top (v = 0)."""

    depth: np.ndarray
    inside: np.ndarray
    frame: "LightFrame | None" = None

    @property
    def resolution(self):
        return self.depth.shape[1:]


def build_thickness_map(depths, front_facing) -> ThicknessMap:
    """Deep thickness map from K depth-peeled layers.

    depths: (K,H,W) distances along the ray (+inf / non-finite where empty), sorted near to
    far per texel; front_facing: (K,H,W) bool, True where the layer's surface faces the
    light (the ray enters an object there). Entering/leaving is counted, so nested or
    intersecting closed objects are handled (inside while the count is > 0).
    """
    d = np.asarray(depths, np.float64)
    f = np.asarray(front_facing, bool)
    if d.ndim != 3 or f.shape != d.shape:
        raise LookdevError(f"need (K,H,W) depths and front flags, got {d.shape}, {f.shape}",
                           key="gummi")
    valid = np.isfinite(d)
    if np.any(np.diff(np.where(valid, d, 1e300), axis=0) < 0):
        raise LookdevError("depth layers must be sorted near to far", key="gummi")
    count = np.zeros(d.shape[1:], np.int64)
    inside = np.zeros(d.shape, np.float32)
    for k in range(d.shape[0]):
        step = np.where(f[k], 1, -1) * valid[k]
        count = np.maximum(count + step, 0)  # a stray back face (open mesh) cannot go below 0
        inside[k] = (count > 0) & valid[k]
    return ThicknessMap(np.where(valid, d, _FAR).astype(np.float32), inside)


def peel_layers(render_fn, K: int):
    """Drive depth peeling with ``render_fn(depth_floor) -> (depth (H,W), front (H,W) bool)``
    (depth_floor None first, then the previous layer's depth; +inf where empty). The values
    passed back as floors are render_fn's own depths (e.g. NDC z from raster.rasterize).
    Stops early once no texel has a further layer. Returns (depths (K',H,W), front (K',H,W)).
    """
    from ..geometry.raster import peel

    layers = [(np.asarray(d, np.float32), f) for d, f in peel(render_fn, K)]
    depths = [d for d, _ in layers]
    fronts = [np.asarray(f, bool) & np.isfinite(d) for d, f in layers]
    if not depths:
        raise LookdevError("thickness map saw no geometry", key="gummi")
    return np.stack(depths), np.stack(fronts)


_CHUNK = 16384  # points per kernel call: one compiled shape per map size, bounded memory


@functools.partial(jax.jit, static_argnames="n")
def _thickness_taps(depth, inside, x, y, z, off, n: int):
    """Mean of bilinear T(z) over a taps x taps box of lookups around each point.

    depth, inside (K,H,W) f32; x, y, z (N,) f32: continuous texel coordinates (integer =
    texel centre) and depth; off (A,) f32 tap offsets in texels along each axis; n: window
    width in texels (texels the box can touch). -> (N,) f32.

    T(z) at a texel is sum_k inside_k * clip(z - t_k, 0, t_{k+1} - t_k): the distance inside
    material up to depth z along the texel's ray. The box of bilinear taps is separable, so
    its weights on the n x n texels under it are an outer product of two 1-D tent sums: each
    texel is read once, not once per tap and corner.
    """
    K, H, W = depth.shape
    dflat, iflat = depth.reshape(K, -1), inside.reshape(K, -1)

    def weights(c, size):
        base = jnp.floor(c + off[0])
        k = base[:, None] + jnp.arange(n, dtype=c.dtype)[None]                       # (N,n)
        w = jnp.maximum(0.0, 1.0 - jnp.abs(c[:, None, None] + off[None, :, None] - k[:, None, :]))
        return jnp.mean(w, axis=1), jnp.clip(k, 0, size - 1).astype(jnp.int32)       # (N,n) each

    wx, cx = weights(x, W)
    wy, cy = weights(y, H)
    flat = cy[:, :, None] * W + cx[:, None, :]                                        # (N,n,n)
    t = dflat[:, flat]                                                                # (K,N,n,n)
    t_next = jnp.concatenate([t[1:], jnp.full_like(t[:1], _FAR)], 0)
    seg = jnp.clip(z[None, :, None, None] - t, 0.0, jnp.maximum(t_next - t, 0.0))
    thick = jnp.sum(iflat[:, flat] * seg, axis=0)                                     # (N,n,n)
    return jnp.einsum("ni,nj,nij->n", wy, wx, thick)


def thickness_at(tmap: ThicknessMap, uv, depth=None, bias: float | None = None,
                 blur: float = 0.0, taps: int = 4, normals=None):
    """Accumulated inside distance up to ``depth`` at map coordinates ``uv``.

    uv (N,2): u in [0,1] left to right, v in [0,1] top to bottom (texel (i,j) centre at
    ((j+.5)/W, (i+.5)/H)); depth (N,): distance along the ray, same units as the layers.
    Or, for a map that carries its LightFrame: thickness_at(tmap, world_points (N,3)).
    bias: subtracted from depth so a point on its own (front) layer reads the thickness
    before it, not a sliver of its neighbour texels' slope. Default (None): 0, or, when
    ``normals`` (N,3) are given with a framed map, one texel's width signed per point:
    subtracted on faces toward the light (entries) and added on faces away from it (exits,
    where T is flat just beyond, so far-side thickness is not shortened). blur: the seed's mapBlur as a box (PCF) footprint width in
    TEXELS (0 = one bilinear lookup); taps x taps bilinear lookups, each evaluated at the
    point's own depth, averaged with equal weights (so the map's mean is kept).
    Returns (N,) float32 >= 0.
    """
    H, W = tmap.resolution
    if depth is None:
        if tmap.frame is None:
            raise LookdevError("thickness_at(points) needs a map built with a LightFrame",
                               key="gummi")
        uv, depth = tmap.frame.uv_depth(np.asarray(uv, np.float64).reshape(-1, 3))
    uv = np.asarray(uv, np.float64).reshape(-1, 2)
    z = np.asarray(depth, np.float64).reshape(-1)
    if bias is None:
        if normals is not None and tmap.frame is not None:
            texel = 2.0 * tmap.frame.half_w / W
            toward = np.asarray(normals, np.float64).reshape(-1, 3) @ tmap.frame.to_light
            z = z - np.where(toward > 0, texel, -texel)
    else:
        z = z - float(bias)
    if blur > 0 and taps > 1:
        off = (np.arange(taps) / (taps - 1) - 0.5) * float(blur)   # texels, along each axis
    else:
        off = np.zeros(1)
    # texels a tap box of this span can touch: its floor positions plus the bilinear neighbour
    n = int(np.floor(off[-1] - off[0] + 1.0 - 1e-9)) + 2
    x = uv[:, 0] * W - 0.5
    y = uv[:, 1] * H - 0.5
    from ..geometry.raster import to_device   # not jnp.asarray: no per-shape XLA program

    args = (to_device(tmap.depth, np.float32), to_device(tmap.inside, np.float32))
    m = len(z)
    out = np.zeros(m, np.float32)
    off = to_device(off, np.float32)
    for s0 in range(0, m, _CHUNK):   # fixed-size chunks (the last one padded): one compile
        k = min(_CHUNK, m - s0)
        xs, ys, zs = (np.pad(a[s0:s0 + k], (0, _CHUNK - k)).astype(np.float32) for a in (x, y, z))
        out[s0:s0 + k] = np.asarray(_thickness_taps(*args, xs, ys, zs, off, n=n))[:k]
    return out


# ------------------------------------------------------------------ light frame (static)

@dataclasses.dataclass(frozen=True)
class LightFrame:
    """Orthographic frame of a thickness map, aimed from ``position`` toward ``look_at``.

    view (4,4) world->camera (camera looks down -Z); half_w, half_h, near, far in length
    units; resolution (H, W). ``to_light`` (3,) unit vector from the scene toward the light.
    """

    view: np.ndarray
    half_w: float
    half_h: float
    near: float
    far: float
    resolution: tuple

    @property
    def to_light(self):
        return np.asarray(self.view[2, :3], np.float32)  # camera +Z = back toward the light

    def proj(self):
        hw, hh, n, f = self.half_w, self.half_h, self.near, self.far
        return np.array([[1 / hw, 0, 0, 0], [0, 1 / hh, 0, 0],
                         [0, 0, -2 / (f - n), -(f + n) / (f - n)], [0, 0, 0, 1]], np.float32)

    def clip(self, points):
        """World points (N,3) -> clip (N,4) for raster.rasterize."""
        p = np.asarray(points, np.float32)
        m = self.proj() @ self.view
        return (p @ m[:, :3].T + m[:, 3]).astype(np.float32)

    def uv_depth(self, points):
        """World points (N,3) -> uv (N,2) in map coordinates, depth (N,) from the near plane."""
        p = np.asarray(points, np.float64)
        c = p @ self.view[:3, :3].T + self.view[:3, 3]
        u = (c[:, 0] / self.half_w + 1) * 0.5
        v = (1 - c[:, 1] / self.half_h) * 0.5
        return np.stack([u, v], 1).astype(np.float32), (-c[:, 2] - self.near).astype(np.float32)

    def ndc_to_distance(self, z_ndc):
        """Orthographic NDC z in [-1, 1] -> distance from the near plane (inf stays inf)."""
        z = np.asarray(z_ndc, np.float64)
        return ((z + 1) * 0.5 * (self.far - self.near)).astype(np.float32)


def light_frame(position, look_at, up, points, resolution=(256, 256), pad: float = 0.05):
    """Orthographic LightFrame looking from ``position`` toward ``look_at`` whose volume
    just covers ``points`` (N,3) (the scene or the translucent objects), padded by ``pad``."""
    from ..geometry.camera import look_at_view

    if np.linalg.norm(np.asarray(look_at, np.float64) - np.asarray(position, np.float64)) == 0:
        raise LookdevError("thickness map needs position != look_at", key="gummi")
    view = look_at_view(position, look_at, up)
    c = np.asarray(points, np.float64) @ view[:3, :3].T + view[:3, 3]
    ext = max(np.ptp(c[:, 0]), np.ptp(c[:, 1]), np.ptp(-c[:, 2]), 1e-6)
    padl = pad * ext
    # Centre the window on the points (the light axis need not pass through them).
    cx, cy = 0.5 * (c[:, 0].min() + c[:, 0].max()), 0.5 * (c[:, 1].min() + c[:, 1].max())
    view[0, 3] -= cx
    view[1, 3] -= cy
    H, W = resolution
    half = 0.5 * max(np.ptp(c[:, 0]), np.ptp(c[:, 1])) + padl
    near = float((-c[:, 2]).min() - padl)
    far = float((-c[:, 2]).max() + padl)
    # square texels: the longer image side gets the longer half extent
    hw, hh = (half * W / H, half) if W >= H else (half, half * H / W)
    return LightFrame(view.astype(np.float32), float(hw), float(hh), near, far,
                      (int(H), int(W)))


def raster_render_fn(frame: LightFrame, vertices, faces, min_items=None):
    """A ``render_fn`` for peel_layers using lookdev.raster (both sides, depth peeling).

    Returns NDC depths (to be fed back as floors); convert with frame.ndc_to_distance.
    Front-facing = the triangle's world normal (CCW winding, outward) points to the light.
    ``min_items``: raster.rasterize's (a raster plan, shading.static.raster_plan).
    """
    from ..geometry import raster

    V = np.asarray(vertices, np.float32)
    F = np.asarray(faces, np.int32)
    clip = frame.clip(V)
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    toward = n @ np.asarray(frame.view[2, :3], np.float64)  # camera +Z = toward the light
    face_front = toward > 0

    def render(floor):
        r = raster.rasterize(clip, F, frame.resolution, depth_floor=floor, min_items=min_items, bary=False)
        tri = np.asarray(r.tri_id)
        front = np.where(tri >= 0, face_front[np.maximum(tri, 0)], False)
        return np.asarray(r.depth), front

    return render


def thickness_map_for(frame: LightFrame, vertices, faces, K: int = 8, min_items=None) -> ThicknessMap:
    """Rasterize closed meshes (merged, outward CCW winding) into a ThicknessMap with up to
    K layers; the map keeps ``frame`` so thickness_at can take world points."""
    d, f = peel_layers(raster_render_fn(frame, vertices, faces, min_items), K)
    dist = np.where(np.isfinite(d), frame.ndc_to_distance(np.where(np.isfinite(d), d, 0)),
                    np.inf)
    return dataclasses.replace(build_thickness_map(dist, f), frame=frame)


def _outward_faces(vertices, faces):
    """Flip a closed mesh's winding if its signed volume is negative (inward normals)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces, np.int64)
    vol = np.sum(np.einsum("ij,ij->i", v[f[:, 0]], np.cross(v[f[:, 1]], v[f[:, 2]])))
    return f[:, ::-1] if vol < 0 else f


def _to_light(light, points):
    """Unit vectors (N,3) float64 from points toward a light (distant: minus its direction)."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    if light.kind == "distant":
        d = -np.asarray(light.direction, np.float64)
        return np.broadcast_to(d / np.linalg.norm(d), p.shape)
    d = np.asarray(light.position, np.float64)[None] - p
    return d / np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-30)


def thickness_map_for_light(light, scene, res: int = 192, layers: int = 8, min_items=None) -> ThicknessMap:
    """Thickness map of a packet light (rect | sphere | point | distant | projector) over the scene's
    CLOSED objects (open meshes take no part: they have no inside). Orthographic, aimed from
    the light toward its look_at (rect) or the objects' centre, ``res`` x ``res`` texels.
    ``min_items``: raster.rasterize's (a raster plan, shading.static.raster_plan)."""
    frame, V, F = light_view(light, scene, res)
    return thickness_map_for(frame, V, F, layers, min_items)


def light_view(light, scene, res: int = 192) -> tuple[LightFrame, np.ndarray, np.ndarray]:
    """(frame, V (N,3) f32, F (M,3) i32): the view :func:`thickness_map_for_light` rasterizes, the
    scene's closed objects merged with outward winding."""
    objs = [o for o in scene.objects if o.closed]
    if not objs:
        raise LookdevError("no closed object for a thickness map", key="gummi")
    vs, fs, off = [], [], 0
    for o in objs:
        vs.append(np.asarray(o.vertices, np.float32))
        fs.append(_outward_faces(o.vertices, o.faces) + off)
        off += len(o.vertices)
    V, F = np.concatenate(vs), np.concatenate(fs).astype(np.int32)
    centre = 0.5 * (V.min(0) + V.max(0))
    ext = float(np.linalg.norm(V.max(0) - V.min(0))) + 1e-6
    if light.kind == "distant":
        d = np.asarray(light.direction, np.float64)
        pos, look = centre - 2 * ext * d / np.linalg.norm(d), centre
    elif light.kind in ("rect", "sphere", "point", "projector"):
        pos = np.asarray(light.position, np.float64)
        look = (np.asarray(light.look_at, np.float64)
                if light.kind in ("rect", "projector") and light.look_at is not None else centre)
        if np.linalg.norm(look - pos) < 1e-9:
            look = centre
        if np.linalg.norm(look - pos) < 1e-6 * ext:
            # a light at the objects' centre has no direction to aim from: look down from above
            pos = centre + np.array([0.0, 2.0 * ext, 0.0])
    else:
        raise LookdevError(f"a {light.kind} light has no thickness map", key="gummi")
    up = light.up if getattr(light, "up", None) is not None else (0.0, 1.0, 0.0)
    return light_frame(pos, look, up, V, (int(res), int(res))), V, F


def gummi_light(light, points, normals):
    """Unabsorbed Gummi irradiance (N,3) of a packet light at points: what the light would
    deliver to a surface facing it (lights.unshadowed_irradiance, colour * intensity
    included; no shadowing, the thickness map does that job) times the (1 - n.l)/2 factor
    (see the module docstring). Multiply by attenuation(falloff, thickness) and amount."""
    from ..geometry.lights import unshadowed_irradiance

    l = _to_light(light, points)   # float64: the far-side factor is a difference near the terminator
    e0 = np.asarray(unshadowed_irradiance(light, points, l))
    n = np.asarray(normals).reshape(-1, 3)
    return (e0 * far_side(n, l)).astype(np.float32)


def far_side(normals, to_light):
    """The (1 - n.l)/2 factor (..., 1) of the module docstring; numpy or JAX arrays."""
    return 0.5 * (1.0 - (normals * to_light).sum(axis=-1, keepdims=True))


# ------------------------------------------------------------------ differentiable part

def attenuation(falloff, thickness):
    """Per-channel transmission clamp(exp(-falloff * thickness), 0, 1) (the seed's Gummi).

    falloff (3,) per length unit (may be traced); thickness (N,) >= 0 -> (N,3) f32.
    Any other shapes broadcast as they are (e.g. falloff (P,1,3) with thickness (P,G,1)).
    Negative thickness (a bias overshoot) counts as 0. NaN-free, finite gradients.
    """
    t = jnp.maximum(jnp.asarray(thickness, jnp.float32), 0.0)
    f = jnp.asarray(falloff, jnp.float32)
    if f.ndim == 1 and t.ndim >= 1 and t.shape[-1] != 1:
        t = t[..., None]
    # exp >= 0 already; minimum, not clip, so the clamp only acts for negative falloff.
    return jnp.minimum(jnp.exp(-f * t), 1.0)


def gummi_radiance(albedo, amount, light, falloff, thickness):
    """The Gummi term of ``shade``: ``amount * albedo / pi * sum_l light_l * attenuation_l``.

    albedo (P,3); amount (P,); light (P,G,3): ``gummi_light`` of each of G lights times the
    light's gummi weight (static); falloff (P,3); thickness (P,G) -> (P,3) float32.
    """
    att = attenuation(jnp.asarray(falloff, jnp.float32)[:, None, :], jnp.asarray(thickness, jnp.float32)[..., None])
    e = jnp.sum(jnp.asarray(light, jnp.float32) * att, axis=1)
    return jnp.asarray(amount, jnp.float32)[:, None] * jnp.asarray(albedo, jnp.float32) * (1.0 / jnp.pi) * e


def gummi_irradiance(normals, to_light, color, falloff, thickness, amount):
    """Gummi light as a diffuse light: (N,3) irradiance-like RGB, to be used like any other
    light's irradiance (times albedo / pi in the diffuse term).

    normals (N,3) unit; to_light (3,) or (N,3) unit vector toward the map's light;
    color (3,): light colour * intensity (* the light's gummi weight); falloff (3,);
    thickness (N,); amount: the preset's [gummi] amount. See the module docstring for the
    (1 - n.l)/2 factor.
    """
    n = jnp.asarray(normals, jnp.float32)
    l = jnp.broadcast_to(jnp.asarray(to_light, jnp.float32), n.shape)
    return (jnp.asarray(amount, jnp.float32) * jnp.asarray(color, jnp.float32)[None, :]
            * attenuation(falloff, thickness) * far_side(n, l))

"""Bread's airy crumb: a marched Voronoi hypertexture under the torn face (course notes ch. 2
section 4.4; issue #18 part 1).

The notes: "The bread interior was a volumetric hypertexture (Perlin and Hoffert, 1989) defined
using a procedural density function ... made up of several layers of procedural voronoi noise",
the crust and the torn-off face "encoded in point clouds which the shader used to modify the
density function", the field deformed "to compress air bubbles which were closer to the crust",
and "it still used scattering to create a soft look". Here, one function per concept:

    density(q)       solid fraction in [0, 1] of LAYERS layers of smooth Voronoi bubbles:
                     prod_l (1 - weight_l * sigmoid((threshold_l - F1(q / scale_l)) / wall))
                     (F1 = textures.smooth_f1, in cell units; a bubble is the ball F1 < threshold)
    crust_profile(s) the compression shift g(s) along the crust normal and the crust mask, for a
                     point at depth s below the crust (static distance, see static.crumb_fields):
                       u = min(s / crust_depth, 1),  K = 1 / (1 - compress)
                       g(s) = (K - 1) s (1 - u)^2,   noise coordinate q = x - g(s) n_crust
                     so along the normal the pattern is scaled by dq/ds = 1 + (K-1)(1-u)(1-3u):
                     K at the crust (bubbles flattened to 1 - compress of their size), 1 at
                     u = 1/3 and again (with zero shift, so no seam) from s = crust_depth on; a
                     slight stretch (down to 1 - (K-1)/3) between. crust mask = 1 - smoothstep(s /
                     crust): solid at the surface, bubbles fading in across the crust's thickness,
                     and the crust's own colour there.
    deform_offsets   the optional deformation texture (static, numpy): an ST map planar-projected
                     in the preset's deform_axes plane replaces those two coordinates before the
                     density, x' = x + deform_amount * (T(x) - x) (formula in its docstring)
    march(...)       front-to-back Beer-Lambert compositing over STEPS fixed steps of length dt:
                       tau_k = rho_k dt, alpha_k = 1 - exp(-tau_k), T_k = exp(-sum_{j<k} tau_j)
                       C = sum_k T_k alpha_k L_k + T_STEPS * behind
                     (Perlin & Hoffert 1989 section 3; Max 1995 "Optical models for direct volume
                     rendering", eq. 5, without in-medium emission between the samples).
    crumb_radiance   at each shaded point on the torn face: march the view ray ``depth`` into the
                     loaf (STEPS = 16 steps, positions static), rho = density * solid * inside,
                     L_k = colour_k / pi * E_k * exp(-t_k / shadow) (E_k the material's blurred
                     scatter irradiance at the march point, t_k the depth along the ray: an open
                     bubble's deeper walls read as shadowed cavities), behind = the un-marched
                     surface radiance; mixed in by amount * torn-face weight.

Cost: STEPS x LAYERS x 27 feature distances per torn-face supersample, nothing elsewhere.
All functions pure JAX, float32, NaN-safe, differentiable in every continuous parameter.
"""
from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from . import textures as _tex

STEPS = 16                 # march steps per torn-face supersample (bounded cost)
LAYERS = 3                 # Voronoi layers (layer_scale / layer_weight / layer_threshold are 3-vectors)
SEEDS = (101, 211, 307)    # one feature layout per layer (textures' integer hash)
SMOOTH_K = 0.02            # smooth-minimum width of F1, cell^2 (textures.smooth_f1)


class CrumbData(eqx.Module):
    """Static crumb data of one photo: Pc torn-face supersamples, STEPS march points each.

    pix (Pc,) i32 index into the photo's shaded points; weight (Pc,) f32 torn-face weight in
    [0, 1]; x (Pc,STEPS,3) f32 march points in object space (packet units); n (Pc,STEPS,3) f32
    unit outward crust normal (object space) at the nearest crust point; s (Pc,STEPS) f32 depth
    below the crust (>= 0); inside (Pc,STEPS) f32 1 inside the closed mesh, else 0; dt (Pc,) f32
    step length (the preset's depth / STEPS); dx (Pc,STEPS,3) f32 the deformation texture's
    offsets at the march points (``deform_offsets``, object space), or None where no preset of the
    photo has ``crumb.deform`` (then the program is the one without deformation, op for op).
    """

    pix: jax.Array
    weight: jax.Array
    x: jax.Array
    n: jax.Array
    s: jax.Array
    inside: jax.Array
    dt: jax.Array
    dx: jax.Array | None = None   # (Pc,STEPS,3) f32 deformation offsets (deform_offsets); None: no texture


def density(q, scale, weight, threshold, wall):
    """Solid fraction (N,) float32 in [0, 1] at noise coordinates ``q`` (N,3) (object space,
    packet units): ``prod_l (1 - weight_l sigmoid((threshold_l - F1_l) / wall))`` over LAYERS
    layers, F1_l = textures.smooth_f1(q / scale_l) in cell units. scale, weight, threshold (N,3) or
    (3,) (one per layer; scale a length), wall (N,) or () (bubble-wall softness, cell units)."""
    q = jnp.asarray(q, jnp.float32)
    scale, weight, threshold = (jnp.broadcast_to(jnp.asarray(a, jnp.float32), q.shape) for a in (scale, weight, threshold))
    wall = jnp.broadcast_to(jnp.asarray(wall, jnp.float32), q.shape[:1])
    solid = jnp.ones(q.shape[:1], jnp.float32)
    for li in range(LAYERS):
        f1 = _tex.smooth_f1(q / scale[:, li:li + 1], seed=SEEDS[li], k=SMOOTH_K)
        bubble = jax.nn.sigmoid((threshold[:, li] - f1) / wall)
        solid = solid * (1.0 - weight[:, li] * bubble)
    return solid


def crust_profile(s, crust, crust_depth, compress):
    """(g (N,), crust_mask (N,)) at depth ``s`` (N,) below the crust (module docstring): the
    noise-coordinate shift along the crust normal, g = (K - 1) s (1 - u)^2 with u = min(s /
    crust_depth, 1), K = 1 / (1 - compress); and 1 - smoothstep(s / crust), 1 in the crust.
    crust, crust_depth > 0 (lengths), compress in [0, 1). float32."""
    s = jnp.maximum(jnp.asarray(s, jnp.float32), 0.0)
    u = jnp.minimum(s / crust_depth, 1.0)
    k1 = compress / (1.0 - compress)          # K - 1
    g = k1 * s * (1.0 - u) ** 2
    v = jnp.minimum(s / crust, 1.0)
    return g, 1.0 - v * v * (3.0 - 2.0 * v)


def solid_fraction(x, n, s, layer_scale, layer_weight, layer_threshold, wall, crust, crust_depth, compress):
    """(solid (N,), crust mask (N,)) float32 of the crumb at points ``x`` (N,3) (object space) at
    depth ``s`` (N,) below the crust, whose outward normal there is ``n`` (N,3): the density of
    the compressed noise coordinate q = x - g(s) n (crust_profile), made solid inside the crust's
    thickness (solid = mask + (1 - mask) density). Parameters per point as in ``density`` and
    ``crust_profile``."""
    g, crusty = crust_profile(s, crust, crust_depth, compress)
    solid = density(x - g[:, None] * n, layer_scale, layer_weight, layer_threshold, wall)
    return crusty + (1.0 - crusty) * solid, crusty


def march(rho, dt, radiance, behind):
    """Front-to-back Beer-Lambert compositing (module docstring). rho (P,K) extinction per
    length (>= 0), dt (P,) step length, radiance (P,K,3) what a step's matter sends back,
    behind (P,3) what lies past the last step. Returns (colour (P,3), transmittance (P,) past
    the last step) float32; rho = 0 everywhere gives (behind, 1) exactly."""
    tau = jnp.asarray(rho, jnp.float32) * jnp.asarray(dt, jnp.float32)[:, None]
    ahead = jnp.cumsum(tau, axis=1) - tau                 # optical depth before step k
    w = jnp.exp(-ahead) * -jnp.expm1(-tau)               # T_k alpha_k
    t_end = jnp.exp(-jnp.sum(tau, axis=1))
    return jnp.sum(w[..., None] * radiance, axis=1) + t_end[:, None] * behind, t_end


def crumb_radiance(base, albedo, amount, color, rho0, layer_scale, layer_weight, layer_threshold, wall, crust,
                   crust_depth, compress, shadow, cr: CrumbData, e_march, deform_amount=None):
    """The base radiance (P,3) with the marched crumb mixed in at the torn face.

    base (P,3) the un-marched surface radiance (diffuse/scatter blend), albedo (P,3) the
    surface's textured albedo (the crust's colour); per torn-face point (Pc, ...): amount,
    rho0 (density, per length), wall, crust, crust_depth, compress, shadow (Pc,); color,
    layer_scale, layer_weight, layer_threshold (Pc,3); ``cr`` the static CrumbData; e_march
    (Pc,STEPS,3) the material's blurred scatter irradiance at the march points; deform_amount
    (Pc,) the blend towards the deformation texture's coordinates, x' = x + deform_amount * cr.dx
    (used only when cr.dx is not None). Returns (P,3):
    base + amount * weight * (march - base) at cr.pix, base elsewhere.
    """
    Pc, K = cr.s.shape
    rep = lambda a: jnp.repeat(a, K, axis=0)  # noqa: E731  per point -> per march point
    x = cr.x
    if cr.dx is not None:   # notes 4.4: x, y replaced by the texture's values before the density
        x = x + deform_amount[:, None, None] * cr.dx
    solid, crusty = solid_fraction(x.reshape(-1, 3), cr.n.reshape(-1, 3), cr.s.reshape(-1), rep(layer_scale),
                                   rep(layer_weight), rep(layer_threshold), rep(wall), rep(crust), rep(crust_depth),
                                   rep(compress))
    solid, crusty = solid.reshape(Pc, K), crusty.reshape(Pc, K)
    rho = rho0[:, None] * solid * cr.inside
    t = (jnp.arange(K, dtype=jnp.float32)[None] + 0.5) * cr.dt[:, None]          # depth along the ray
    alb = albedo[cr.pix]
    col = color[:, None] + crusty[..., None] * (alb[:, None] - color[:, None])
    rad = col * (1.0 / math.pi) * e_march * jnp.exp(-t / shadow[:, None])[..., None]
    behind = base[cr.pix]
    c, _ = march(rho, cr.dt, rad, behind)
    mix = (amount * cr.weight)[:, None]
    return base.at[cr.pix].set(behind + mix * (c - behind))


# ------------------------------------------------------------------ static geometry (numpy)

def march_points(pos, view, depth, steps: int = STEPS):
    """World march points (P,steps,3) float32 along the view ray into the surface: pos - view
    (k + 1/2) depth / steps, k = 0..steps-1 (mid-points of the steps). pos, view (P,3) (view =
    unit direction to the camera), depth (P,) or scalar."""
    dt = np.broadcast_to(np.asarray(depth, np.float64), (len(pos),)) / steps
    t = (np.arange(steps) + 0.5)[None] * dt[:, None]
    return (np.asarray(pos, np.float64)[:, None] - np.asarray(view, np.float64)[:, None] * t[..., None]).astype(np.float32)


def nearest_surface(points, samples, sample_normals):
    """(distance (N,), unit normal (N,3), outside (N,) bool) of ``points`` (N,3) to the nearest of
    the surface ``samples`` (M,3) with outward ``sample_normals`` (M,3): the nearest-sample
    distance (error ~ the sample spacing squared over the curvature radius) and the sign test
    ``(p - sample) . normal > 0``. numpy float64 in, float32 out; static, parameter-free."""
    from scipy.spatial import cKDTree

    pts = np.asarray(points, np.float64).reshape(-1, 3)
    if len(samples) == 0:
        return np.full(len(pts), np.inf, np.float32), np.zeros((len(pts), 3), np.float32), np.ones(len(pts), bool)
    d, i = cKDTree(np.asarray(samples, np.float64)).query(pts, k=1)
    nn = np.asarray(sample_normals, np.float64)[i]
    outside = np.einsum("nc,nc->n", pts - np.asarray(samples, np.float64)[i], nn) > 0
    return d.astype(np.float32), nn.astype(np.float32), outside


def plane_weight(points, normals, point, normal, tol):
    """Torn-face weight (N,) float32 in [0, 1] of a plane (object space): 1 on the plane (within
    ``tol``, a length) where the geometric normal faces along ``normal`` (cosine > 0.98), falling
    to 0 at cosine 0.9; 0 elsewhere. points, normals (N,3) object space."""
    n = np.asarray(normal, np.float64)
    n = n / max(np.linalg.norm(n), 1e-30)
    d = (np.asarray(points, np.float64) - np.asarray(point, np.float64)) @ n
    c = np.asarray(normals, np.float64) @ n
    return (np.clip((c - 0.9) / 0.08, 0.0, 1.0) * (np.abs(d) <= tol)).astype(np.float32)


def deform_offsets(x, texture, axes: str, scale: float):
    """Offsets (N,3) float32 of the deformation texture at object-space points ``x`` (N,3) (course
    notes ch. 2 section 4.4: "before evaluating the density function, the x and y positions of the
    current point were replaced by the value obtained from the texture map", planar projection).

    ``axes`` = "ab" (e.g. "xy"): the texture lies in the a-b plane, projected along the third
    axis, centred on the object-space origin and ``scale`` (a length) wide and high:
        u = 1/2 + x_a / scale  (left to right),  t = 1/2 + x_b / scale  (bottom to top)
    ``texture`` (H,W,C>=2) float, row 0 the top, is read bilinearly (geometry.lights.bilinear,
    edge-clamped) and its R, G give the new coordinates in the same units (an ST map):
        x_a' = (R - 1/2) scale,  x_b' = (G - 1/2) scale,  x_c' = x_c
    so the identity texture is R = u, G = t. Returns x' - x (zero along the projection axis);
    the renderer blends x + deform_amount * (x' - x). Static: numpy float64 inside."""
    from ..geometry.lights import bilinear

    ia, ib = ("xyz".index(axes[0]), "xyz".index(axes[1]))
    x = np.asarray(x, np.float64).reshape(-1, 3)
    u = 0.5 + x[:, ia] / scale
    t = 0.5 + x[:, ib] / scale
    rg = bilinear(np.asarray(texture, np.float64)[..., :2], u, 1.0 - t)
    d = np.zeros_like(x)
    d[:, ia] = (rg[:, 0] - 0.5) * scale - x[:, ia]
    d[:, ib] = (rg[:, 1] - 0.5) * scale - x[:, ib]
    return d.astype(np.float32)

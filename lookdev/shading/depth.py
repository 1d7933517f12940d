"""View-depth tint and edge transmission (``[depth_tint]``; issue #13, extension 2).

The seed's soup shader "had different controls for color, depth tinting, floating oil and
bubbles ... For clearer soups the depth tinting was critical to get a sense of translucency
and volume" (course notes, chapter 2, the soup section of the story-driven effects). Here the
depth is the distance ``t`` the VIEW ray travels inside the closed food object, from the
shaded point (where it enters) to the back face (where it leaves): thin edges and small
pieces have a short ``t`` and read as translucent, showing what lies behind them.

Static part (numpy, built once per photo, only where a bound preset has ``[depth_tint]``):
``view_depth`` depth-peels the camera view (``geometry.raster.peel``, the one peeling loop,
driven through ``gummi.peel_layers`` as the Gummi thickness maps are, with their outward-
winding rule ``gummi._outward_faces``) at the G-buffer's supersample resolution and with its
clip matrix, so layer 0 is the shaded surface itself. Per shaded point: ``t`` (entry to the
first exit, where the count of closed surfaces crossed returns to 0), ``w`` (1 where that
exit was found on a closed object, else 0: open meshes and unpaired layers are left alone)
and ``open`` (1 where nothing lies behind the exit, so the ray leaves the scene and sees the
photo's dome; 0 where a board or another piece lies behind).

What lies behind (our choice): where the ray leaves the scene, the dome's radiance in the
view direction (``background.dome_radiance``: the dome is uniform; black without a dome, as
the render's background). Where other geometry lies behind, its radiance is taken to be the
food's own (the term leaves the point unchanged): shading the hidden board point would need
its own light and texture static data for every edge point, and none of the reference
packets with a translucent rim (chicken-slab, potato-sphere, apple-wedge) has geometry behind
the food in view.

Differentiable part (JAX): ``transmittance`` and ``depth_tint``, see their docstrings.
"""
from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

_EPS = 1e-6


class DepthData(eqx.Module):
    """Static view-depth data of the shaded points (P of them), float32.

    t (P,): view path length inside the closed object the point lies on, packet units, >= 0
    (0 where ``w`` is 0); w (P,): 1 where the ray's exit was found, else 0; open (P,): 1 where
    nothing lies behind the exit; behind (3,): RGB linear Rec.709 radiance seen where the ray
    leaves the scene (the dome, 0 without one).
    """

    t: jax.Array
    w: jax.Array
    open: jax.Array
    behind: jax.Array


def ndc_to_view_depth(z_ndc, near: float, far: float):
    """OpenGL perspective NDC z in [-1, 1] (``camera.perspective``) -> linear view depth
    d = -z_camera: z_ndc = (f + n)/(f - n) - 2 f n / ((f - n) d), so
    d = 2 f n / ((f + n) - z_ndc (f - n)). numpy float64 (N,) -> (N,)."""
    z = np.asarray(z_ndc, np.float64)
    n, f = float(near), float(far)
    return 2.0 * f * n / np.maximum((f + n) - z * (f - n), 1e-30)


def view_depth(scene, clip, resolution, sub, view_dirs, forward, near: float, far: float, behind,
               layers: int = 8, first=None, min_items=None) -> DepthData:
    """Per shaded point, the view path inside the closed object it lies on (module docstring).

    scene: geometry.scene.Scene; clip (V,4): the G-buffer's clip coordinates of the merged
    vertices (``static.gbuffer``'s "clip"); resolution (Hs, Ws): the supersampled G-buffer
    size; sub (P,) i32: each shaded point's flat index into it; view_dirs (P,3) unit
    direction point -> camera; forward (3,) unit camera viewing direction; near, far: the
    G-buffer's clip planes; behind (3,) radiance where the ray leaves the scene; layers: the
    most depth layers peeled (a ray crossing more surfaces keeps w = 0 past them); first: the
    G-buffer's own (depth (Hs,Ws) NDC, tri (Hs,Ws) i32) raster of the same clip, used as layer 0
    instead of rendering it again (None: rendered here); min_items: the G-buffer's raster plan
    (``raster.rasterize``; the same triangles and view, so the same compiled program).
    """
    from ..geometry import raster
    from ..geometry.scene import merged
    from . import gummi

    V, F, face_obj = merged(scene)
    F = np.array(F, np.int64)
    closed = np.array([o.closed for o in scene.objects], bool)
    for oi, o in enumerate(scene.objects):
        sel = face_obj == oi
        if o.closed and np.any(sel):   # entries / exits by facing, so closed faces point outward
            F[sel] = gummi._outward_faces(V, F[sel])
    F = F.astype(np.int32)
    Vd = np.asarray(V, np.float64)
    fn = np.cross(Vd[F[:, 1]] - Vd[F[:, 0]], Vd[F[:, 2]] - Vd[F[:, 0]])
    P = len(sub)
    zero = np.zeros(P, np.float32)
    if P == 0 or not np.any(closed):
        return DepthData(raster.to_device(zero), raster.to_device(zero), raster.to_device(zero),
                         raster.to_device(behind, np.float32))
    clip_j = raster.to_device(clip, np.float32)
    faces_j = raster.to_device(F)

    def render(floor):
        r = raster.rasterize(clip_j, faces_j, resolution, depth_floor=floor, min_items=min_items)
        return np.asarray(r.depth), np.asarray(r.tri_id)

    peeled = raster.peel(render, layers, first)   # (depth NDC (Hs,Ws), tri (Hs,Ws)) per layer, nearest first
    sub = np.asarray(sub, np.int64)
    d = np.stack([ndc_to_view_depth(np.where(np.isfinite(z.reshape(-1)[sub]), z.reshape(-1)[sub], 0.0), near, far)
                  for z, _ in peeled])                                       # (K,P) view depth
    tri = np.stack([t.reshape(-1)[sub] for _, t in peeled])                  # (K,P), -1 = no layer
    ray = -np.asarray(view_dirs, np.float64)                                 # camera -> point
    K = len(peeled)
    tc = np.maximum(tri, 0)
    # a layer's face enters the object when its outward normal faces the camera (against the ray)
    front = np.einsum("kpc,pc->kp", fn[tc], ray) < 0
    on_closed = (tri >= 0) & closed[face_obj[tc]]
    count = np.where(on_closed[0] & front[0], 1, 0)                           # inside after layer 0
    done = count == 0                                                        # not entering: w = 0
    w = np.zeros(P, bool)
    t_view = np.zeros(P, np.float64)
    is_open = np.zeros(P, bool)
    for k in range(1, K):
        live = ~done & (tri[k] >= 0)
        blocked = live & ~on_closed[k]          # an open mesh inside the food: leave the point alone
        done |= blocked
        live &= ~blocked
        count = np.where(live, count + np.where(front[k], 1, -1), count)
        exit_ = live & (count <= 0)
        w |= exit_
        t_view = np.where(exit_, d[k] - d[0], t_view)
        after = tri[k + 1] >= 0 if k + 1 < K else np.zeros(P, bool)
        is_open = np.where(exit_, ~after, is_open)
        done |= exit_ | (~done & (tri[k] < 0))
    # view depth is along the camera axis; the path along the ray is longer by 1 / cos
    cos = np.maximum(ray @ np.asarray(forward, np.float64), 1e-3)
    t_path = np.where(w, np.maximum(t_view, 0.0) / cos, 0.0)
    dev = raster.to_device   # not jnp.asarray: no per-shape XLA program
    return DepthData(t=dev(t_path, np.float32), w=dev(w, np.float32), open=dev(is_open & w, np.float32),
                     behind=dev(behind, np.float32))


# ------------------------------------------------------------------ differentiable part

def transmittance(t, distance, color):
    """Per-channel transmittance of the view path: ``T = color ** (t / distance)``, i.e.
    ``exp(-(t / distance) * (-ln color))`` (Beer-Lambert with ``color`` the transmittance at
    ``distance``, so a redder ``color`` lets red pass further than blue).

    t (P,) >= 0, packet units; distance (P,) > 0, packet units; color (P,3) in [0, 1].
    -> (P,3) float32 in [0, 1]. NaN-safe: ``distance`` and ``color`` are floored at 1e-6
    before the division and the log, so gradients stay finite at the bounds' edges."""
    t = jnp.maximum(jnp.asarray(t, jnp.float32), 0.0)
    d = jnp.maximum(jnp.asarray(distance, jnp.float32), _EPS)
    k = -jnp.log(jnp.clip(jnp.asarray(color, jnp.float32), _EPS, 1.0))   # optical depth per distance
    return jnp.exp(-(t / d)[:, None] * k)


def depth_tint(body, amount, distance, color, dd: DepthData):
    """The ``[depth_tint]`` term: the food's body radiance thinned and tinted by its view depth,
    what lies behind seen through it.

        T   = transmittance(t, distance, color)                  (P,3)
        a_p = amount * w                                         (P,)
        L_behind = open * behind + (1 - open) * body             (P,3)
        out = (1 - a_p T) * body + a_p T * L_behind              (P,3)

    ``(1 - a_p T) * body`` is the soup shader's depth tint (course notes ch. 2: "depth
    tinting ... a sense of translucency and volume"): where the view path is short the food is
    thinned channel by channel (the channel that passes furthest, red for a red ``color``,
    thinned most, so thin edges turn cool), where it is long (T -> 0) it keeps its full
    colour. One colour serves both halves: a separate tint of the food would be a product the
    photos could not tell apart from ``amount`` and ``color``. ``a_p T * L_behind`` is the edge
    transmission: the dome behind shows through, tinted by T. Where other geometry lies behind
    (open = 0) the point is left as it is (module docstring).

    body (P,3): the food's scattered radiance below its surface reflections (``shade_terms``
    passes the base after the crumb; Gummi, light that already came through the food's thickness
    from a light, is added after this term, so a backlit thin rim keeps its glow); amount (P,) in [0, 1]; distance (P,) > 0 packet units; color (P,3) in [0, 1];
    dd: DepthData. -> (P,3) float32. With amount 0, ``out == body`` exactly.
    """
    body = jnp.asarray(body, jnp.float32)
    a = (jnp.asarray(amount, jnp.float32) * dd.w)[:, None] * transmittance(dd.t, distance, color)
    behind = dd.open[:, None] * dd.behind[None, :] + (1.0 - dd.open[:, None]) * body
    # body + a (L_behind - body): the same mix, written so that a = 0 or L_behind = body
    # (something behind) give ``body`` bit for bit
    return body + a * (behind - body)

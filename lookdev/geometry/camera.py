"""Camera maths: view / projection matrices, primary rays, point projection.

Conventions (shared with lookdev.raster):
- Right-handed world. Camera space: the camera looks down -Z, +X right, +Y up.
- Clip space is OpenGL-style: visible points have -w <= x, y, z <= w; NDC = clip.xyz / w.
  NDC z = -1 at the near plane, +1 at the far plane.
- Pixel coordinates are continuous: x to the right in [0, W], y DOWN in [0, H]
  (row 0 = top of the picture); the centre of pixel (row i, column j) is (j + 0.5, i + 0.5).
  NDC y = +1 is the top edge of the picture.

All functions return float32 numpy arrays when given numpy / python input, and
jnp arrays when given jnp input (they use the array namespace of `position` / `points`),
so they can be used inside jit.
"""
from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np

from lookdev.io.errors import LookdevError

__all__ = [
    "view_matrix",
    "perspective",
    "orthographic",
    "camera_rays",
    "to_clip",
    "project",
    "camera_matrices",
    "look_at_view",
]


def _xp(*arrays):
    """numpy unless any input is a jax array / tracer (then jnp)."""
    return jnp if any(isinstance(a, jax.Array) for a in arrays) else np


def _unpack_camera(cam):
    """Accept a packet.Camera-like object (position, look_at, up, fov_y_deg attributes) or a dict."""
    if isinstance(cam, dict):
        return cam["position"], cam["look_at"], cam.get("up", (0.0, 1.0, 0.0)), cam["fov_y_deg"]
    return cam.position, cam.look_at, getattr(cam, "up", (0.0, 1.0, 0.0)), cam.fov_y_deg


def _basis(position, look_at, up, xp, dtype=None):
    """Orthonormal camera basis (right, true_up, forward) in world space, float32.

    Raises LookdevError for position == look_at or up parallel to the view direction
    (only checked for concrete numpy input; under jit the result would be NaN-free but meaningless).
    """
    dt = xp.float32 if dtype is None else dtype
    p = xp.asarray(position, dtype=dt)
    t = xp.asarray(look_at, dtype=dt)
    u = xp.asarray(up, dtype=dt)
    f = t - p
    fn = xp.sqrt(xp.sum(f * f))
    r = xp.cross(f, u)
    rn = xp.sqrt(xp.sum(r * r))
    un = xp.sqrt(xp.sum(u * u))
    if xp is np:
        if not np.all(np.isfinite(np.concatenate([p, t, u]))):
            raise LookdevError("camera position / look_at / up must be finite", key="camera")
        if fn <= 1e-12 * max(1.0, float(np.abs(p).max())):
            raise LookdevError("camera position equals look_at: no view direction", key="camera.look_at")
        if un == 0 or rn <= 1e-6 * fn * un:
            raise LookdevError("camera up vector is parallel to the view direction", key="camera.up")
    # guarded divisions keep gradients finite under jit
    f = f / xp.maximum(fn, 1e-30)
    r = r / xp.maximum(rn, 1e-30)
    v = xp.cross(r, f)
    return r, v, f, p


def view_matrix(position, look_at, up=(0.0, 1.0, 0.0)):
    """World -> camera matrix.

    Args:
      position, look_at, up: (3,) world-space points / vector. `up` need not be orthogonal
        to the view direction; it is projected to the camera's vertical.
    Returns:
      (4, 4) float32. Camera space: looks down -Z, +Y up, +X right (right-handed).
    Raises:
      LookdevError if position == look_at or up is parallel to the view direction.
    """
    xp = _xp(position, look_at, up)
    r, v, f, p = _basis(position, look_at, up, xp)
    rot = xp.stack([r, v, -f])  # rows: camera axes in world coordinates
    trans = -(rot @ p)
    top = xp.concatenate([rot, trans[:, None]], axis=1)
    bottom = xp.asarray([[0.0, 0.0, 0.0, 1.0]], dtype=xp.float32)
    return xp.concatenate([top, bottom], axis=0).astype(xp.float32)


def look_at_view(eye, target, up=None):
    """World -> view (4,4) float64 numpy for light views (shadow, thickness maps): the same basis as
    ``view_matrix``, but an ``up`` that is None or within ~2.6 degrees of the view direction is
    replaced by world +Y (or +X when the view is within ~26 degrees of vertical), so any light
    direction gets a deterministic frame instead of an error."""
    eye = np.asarray(eye, np.float64)
    f = np.asarray(target, np.float64) - eye
    fn = np.linalg.norm(f)
    if not fn > 0:
        raise LookdevError("a light view needs its position != its target", key="light")
    f = f / fn
    u = None if up is None else np.asarray(up, np.float64)
    if u is None or not np.linalg.norm(u) > 0 or abs(np.dot(u / np.linalg.norm(u), f)) > 0.999:
        u = np.array([0.0, 1.0, 0.0]) if abs(f[1]) < 0.9 else np.array([1.0, 0.0, 0.0])
    r, v, f, p = _basis(eye, eye + f, u, np, dtype=np.float64)
    rot = np.stack([r, v, -f])
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = -rot @ p
    return out


def perspective(fov_y_deg, aspect, near, far):
    """OpenGL-style perspective clip matrix (camera looks down -Z).

    Args:
      fov_y_deg: vertical field of view in degrees, in (0, 180).
      aspect: width / height.
      near, far: positive distances, near < far.
    Returns:
      (4, 4) float32; clip = M @ [x, y, z, 1]; NDC z = -1 at near, +1 at far; w = -z_cam.
    """
    if not (0.0 < float(fov_y_deg) < 180.0):
        raise LookdevError(f"fov_y_deg must be in (0, 180), got {fov_y_deg}", key="camera.fov_y_deg")
    if not (0.0 < float(near) < float(far)) or float(aspect) <= 0:
        raise LookdevError(f"need 0 < near < far and aspect > 0 (near={near}, far={far}, aspect={aspect})")
    f = 1.0 / math.tan(math.radians(float(fov_y_deg)) / 2.0)
    n, fa = float(near), float(far)
    return np.array(
        [
            [f / float(aspect), 0, 0, 0],
            [0, f, 0, 0],
            [0, 0, (fa + n) / (n - fa), 2 * fa * n / (n - fa)],
            [0, 0, -1, 0],
        ],
        dtype=np.float32,
    )


def orthographic(half_w, half_h, near, far):
    """OpenGL-style orthographic clip matrix (camera looks down -Z).

    Args:
      half_w, half_h: half extents of the view volume (camera-space units).
      near, far: distances along -Z, near < far (near may be negative for orthographic).
    Returns:
      (4, 4) float32; w = 1; NDC z = -1 at near, +1 at far.
    """
    hw, hh, n, fa = float(half_w), float(half_h), float(near), float(far)
    if hw <= 0 or hh <= 0 or not n < fa:
        raise LookdevError(f"need half_w, half_h > 0 and near < far (got {hw}, {hh}, {n}, {fa})")
    return np.array(
        [
            [1 / hw, 0, 0, 0],
            [0, 1 / hh, 0, 0],
            [0, 0, -2 / (fa - n), -(fa + n) / (fa - n)],
            [0, 0, 0, 1],
        ],
        dtype=np.float32,
    )


def camera_matrices(position, look_at, up, fov_y_deg, H, W, near, far):
    """(view (4,4), proj (4,4)) float32 for a pinhole camera rendering an H x W image."""
    return view_matrix(position, look_at, up), perspective(fov_y_deg, W / H, near, far)


def camera_rays(position, look_at=None, up=None, fov_y_deg=None, H=None, W=None):
    """Primary rays of a pinhole camera through pixel centres.

    Call as camera_rays(position, look_at, up, fov_y_deg, H, W) or camera_rays(cam, H, W)
    with a packet.Camera-like object (attributes position, look_at, up, fov_y_deg).

    Returns:
      origins (H, W, 3) float32 (all = position), dirs (H, W, 3) float32 unit vectors, world space.
      Row 0 is the top of the picture; aspect = W / H; fov_y_deg is the full vertical angle
      between the top and bottom picture edges.
    """
    if fov_y_deg is None:  # camera_rays(cam, H, W)
        cam, H, W = position, look_at, up
        position, look_at, up, fov_y_deg = _unpack_camera(cam)
    H, W = int(H), int(W)
    xp = _xp(position, look_at, up)
    r, v, f, p = _basis(position, look_at, up, xp)
    t = math.tan(math.radians(float(fov_y_deg)) / 2.0)
    xs = ((xp.arange(W, dtype=xp.float32) + 0.5) / W * 2.0 - 1.0) * t * (W / H)
    ys = (1.0 - (xp.arange(H, dtype=xp.float32) + 0.5) / H * 2.0) * t
    d = xs[None, :, None] * r + ys[:, None, None] * v + f  # (H, W, 3)
    d = d / xp.sqrt(xp.sum(d * d, axis=-1, keepdims=True))
    o = xp.broadcast_to(p, (H, W, 3))
    return o.astype(xp.float32), d.astype(xp.float32)


def to_clip(points, view, proj):
    """World points (N, 3) -> clip coordinates (N, 4) float32 = proj @ view @ [p, 1]."""
    xp = _xp(points, view, proj)
    pts = xp.asarray(points, dtype=xp.float32)
    m = xp.asarray(proj, dtype=xp.float32) @ xp.asarray(view, dtype=xp.float32)
    return (pts @ m[:, :3].T + m[:, 3][None, :]).astype(xp.float32)


def project(points, view, proj, H, W):
    """Project world points to continuous pixel coordinates.

    Args:
      points: (N, 3) world positions.
      view, proj: (4, 4) matrices (see view_matrix, perspective / orthographic).
      H, W: image size.
    Returns:
      xy (N, 2) float32 pixel coordinates (x right, y down; pixel (i, j) centre = (j+0.5, i+0.5)),
      depth (N,) float32 NDC z in [-1, 1] for points inside the view volume.
      Points with w <= 0 (behind a perspective camera) get NaN.
    """
    xp = _xp(points, view, proj)
    c = to_clip(points, view, proj)
    w = c[:, 3]
    ok = w > 0
    ws = xp.where(ok, w, 1.0)
    x = (c[:, 0] / ws + 1.0) * 0.5 * W
    y = (1.0 - c[:, 1] / ws) * 0.5 * H
    z = c[:, 2] / ws
    nan = xp.float32(np.nan)
    xy = xp.stack([xp.where(ok, x, nan), xp.where(ok, y, nan)], axis=-1)
    return xy.astype(xp.float32), xp.where(ok, z, nan).astype(xp.float32)

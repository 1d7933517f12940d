"""Camera maths against hand-derived values and cross-checks between functions."""
import os

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax.numpy as jnp
import numpy as np
import pytest

from lookdev.geometry import camera
from lookdev.io.errors import LookdevError


def test_view_matrix_axes_and_orthonormality():
    pos, look = np.array([1.0, 2.0, 5.0]), np.array([1.0, 2.0, 0.0])
    V = camera.view_matrix(pos, look, [0, 3.0, 0.4])  # up not orthogonal: projected
    assert V.dtype == np.float32 and V.shape == (4, 4)
    R = V[:3, :3]
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
    assert np.linalg.det(R) > 0  # right-handed
    np.testing.assert_allclose(V @ np.append(pos, 1), [0, 0, 0, 1], atol=1e-6)
    # look_at is straight ahead on -Z at distance 5
    np.testing.assert_allclose(V @ np.append(look, 1), [0, 0, -5, 1], atol=1e-5)
    # world +Y stays camera +Y, world +X is camera +X here
    np.testing.assert_allclose(R @ [0, 1, 0], [0, 1, 0], atol=1e-6)
    np.testing.assert_allclose(R @ [1, 0, 0], [1, 0, 0], atol=1e-6)


def test_view_matrix_errors():
    with pytest.raises(LookdevError, match="look_at"):
        camera.view_matrix([1, 1, 1], [1, 1, 1], [0, 1, 0])
    with pytest.raises(LookdevError, match="parallel"):
        camera.view_matrix([0, 5, 0], [0, 0, 0], [0, 1, 0])
    with pytest.raises(LookdevError):
        camera.perspective(0, 1, 0.1, 10)
    with pytest.raises(LookdevError):
        camera.perspective(40, 1, 1.0, 0.5)
    with pytest.raises(LookdevError):
        camera.orthographic(1, 1, 2, 1)


def test_perspective_near_far_and_fov():
    P = camera.perspective(60.0, 2.0, 0.5, 20.0)
    def ndc(p):
        c = P @ np.append(p, 1.0)
        return c[:3] / c[3]
    np.testing.assert_allclose(ndc([0, 0, -0.5])[2], -1, atol=1e-6)
    np.testing.assert_allclose(ndc([0, 0, -20])[2], 1, atol=1e-5)
    t = np.tan(np.radians(30))
    np.testing.assert_allclose(ndc([0, 3 * t, -3])[1], 1, atol=1e-6)  # top edge of the fov
    np.testing.assert_allclose(ndc([2 * 3 * t, 0, -3])[0], 1, atol=1e-6)  # aspect 2


def test_orthographic():
    O = camera.orthographic(2.0, 1.0, -1.0, 3.0)
    np.testing.assert_allclose(O @ [2, 1, 1, 1], [1, 1, -1, 1], atol=1e-6)
    np.testing.assert_allclose(O @ [-2, -1, -3, 1], [-1, -1, 1, 1], atol=1e-6)


def test_rays_agree_with_projection():
    pos, look, up, fov, H, W = [0.3, 1.0, 4.0], [0.0, 0.2, 0.0], [0, 1, 0], 35.0, 6, 10
    o, d = camera.camera_rays(pos, look, up, fov, H, W)
    assert o.shape == (H, W, 3) and d.shape == (H, W, 3) and d.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(d, axis=-1), 1, atol=1e-6)
    # points along each ray project back onto that pixel's centre
    pts = (o + 2.5 * d).reshape(-1, 3)
    V = camera.view_matrix(pos, look, up)
    P = camera.perspective(fov, W / H, 0.1, 100)
    xy, depth = camera.project(pts, V, P, H, W)
    jj, ii = np.meshgrid(np.arange(W) + 0.5, np.arange(H) + 0.5)
    np.testing.assert_allclose(xy[:, 0], jj.ravel(), atol=1e-4)
    np.testing.assert_allclose(xy[:, 1], ii.ravel(), atol=1e-4)  # row 0 = top
    assert np.all((depth > -1) & (depth < 1))
    # row 0 looks upwards relative to the last row
    cam_up = V[1, :3]
    assert d[0, W // 2] @ cam_up > 0 > d[-1, W // 2] @ cam_up
    # the vertical angle between top and bottom picture edges equals fov (via edge rays)
    half = np.degrees(np.arctan(np.tan(np.radians(fov / 2)) * (1 - 1 / H)))
    centre = np.array(look) - np.array(pos)
    centre /= np.linalg.norm(centre)
    top = d[0].mean(0)
    assert abs(np.degrees(np.arccos(np.clip((top / np.linalg.norm(top)) @ centre, -1, 1))) - half) < 0.5


def test_camera_object_and_jnp_inputs():
    class Cam:
        position, look_at, up, fov_y_deg = (0.0, 0.0, 3.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), 40.0

    o1, d1 = camera.camera_rays(Cam(), 4, 4)
    o2, d2 = camera.camera_rays(jnp.asarray(Cam.position), jnp.asarray(Cam.look_at), jnp.asarray(Cam.up), 40.0, 4, 4)
    np.testing.assert_allclose(d1, np.asarray(d2), atol=1e-6)
    V = camera.view_matrix(jnp.asarray([0.0, 0, 3]), jnp.asarray([0.0, 0, 0]), jnp.asarray([0.0, 1, 0]))
    np.testing.assert_allclose(np.asarray(V), camera.view_matrix([0, 0, 3], [0, 0, 0], [0, 1, 0]), atol=1e-6)


def test_project_behind_camera_is_nan():
    V = camera.view_matrix([0, 0, 3], [0, 0, 0], [0, 1, 0])
    P = camera.perspective(40, 1, 0.1, 10)
    xy, z = camera.project(np.array([[0, 0, 5.0], [0, 0, 0.0]]), V, P, 8, 8)
    assert np.all(np.isnan(xy[0])) and np.isnan(z[0])
    np.testing.assert_allclose(xy[1], [4, 4], atol=1e-5)

"""Tests for lookdev.gummi: deep thickness maps against analytic chords, attenuation."""
import os
from types import SimpleNamespace

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from lookdev.shading import gummi as G
from lookdev.io.errors import LookdevError

# Orthographic test map: rays travel along -z from z = Z0, covering [-EXT, EXT]^2.
Z0, EXT, RES = 5.0, 2.0, 96


def sphere_render_fn(spheres, res=RES):
    """Tiny independent ray caster: render_fn(floor) -> nearest hit depth > floor + eps."""
    j = (np.arange(res) + 0.5) / res
    xs = -EXT + 2 * EXT * j            # columns, left to right
    ys = EXT - 2 * EXT * j             # rows, top to bottom
    X, Y = np.meshgrid(xs, ys)
    hits, fronts = [], []
    for (cx, cy, cz), r in spheres:
        d2 = r * r - (X - cx) ** 2 - (Y - cy) ** 2
        ok = d2 > 0
        h = np.sqrt(np.where(ok, d2, 0))
        zc = Z0 - cz                    # depth of the centre
        hits += [np.where(ok, zc - h, np.inf), np.where(ok, zc + h, np.inf)]
        fronts += [np.ones_like(ok), np.zeros_like(ok)]
    hits = np.stack(hits).astype(np.float32)  # floors come back as float32
    fronts = np.stack(fronts).astype(bool)

    def render(floor):
        f = np.full((res, res), -np.inf) if floor is None else floor
        cand = np.where(hits > f[None], hits, np.inf)
        k = np.argmin(cand, axis=0)
        d = np.take_along_axis(cand, k[None], 0)[0]
        fr = np.take_along_axis(fronts, k[None], 0)[0]
        return d.astype(np.float32), fr & np.isfinite(d)

    return render


def uv_depth(points):
    p = np.asarray(points, np.float64)
    uv = np.stack([(p[:, 0] + EXT) / (2 * EXT), (EXT - p[:, 1]) / (2 * EXT)], 1)
    return uv, Z0 - p[:, 2]


def make_map(spheres, K=8):
    d, f = G.peel_layers(sphere_render_fn(spheres), K)
    return G.build_thickness_map(d, f)


def test_single_sphere_chord_within_1_percent():
    R = 1.2
    tmap = make_map([((0.0, 0.0, 0.0), R)])
    # (near the silhouette the chord changes faster than one texel resolves: ~1.5 % at 0.85 R)
    for b in (0.0, 0.25, 0.5, 0.75):
        for ang in (0.0, 1.1):
            x, y = b * R * np.cos(ang), b * R * np.sin(ang)
            zfar = -np.sqrt(R * R - x * x - y * y)
            uv, dep = uv_depth([[x, y, zfar]])
            t = G.thickness_at(tmap, uv, dep, bias=1e-4)[0]
            chord = 2 * np.sqrt(R * R - x * x - y * y)
            assert abs(t - chord) < 0.01 * chord, (b, t, chord)
    # a point on the lit (front) side reads ~0: without bias only a sliver from the texels'
    # slope, with a bias of about a texel exactly 0; a point in the middle half the chord
    uv, dep = uv_depth([[0.3, 0.0, np.sqrt(R * R - 0.09)], [0.3, 0.0, 0.0]])
    assert G.thickness_at(tmap, uv, dep)[0] < 0.01
    assert G.thickness_at(tmap, uv, dep, bias=2 * EXT / RES)[0] == 0.0
    t = G.thickness_at(tmap, uv, dep, bias=1e-4)
    assert abs(t[1] - np.sqrt(R * R - 0.09)) < 0.01 * np.sqrt(R * R - 0.09)


def test_two_spheres_on_one_ray_add():
    s1, s2 = ((0.1, 0.0, 1.6), 1.0), ((0.0, 0.0, -1.4), 0.9)
    tmap = make_map([s1, s2])
    x, y = 0.2, 0.1
    c1 = 2 * np.sqrt(1.0 - (x - 0.1) ** 2 - y ** 2)
    h2 = np.sqrt(0.81 - x ** 2 - y ** 2)
    pts = [[x, y, 0.0],            # between the spheres: only the first chord
           [x, y, -1.4 + h2],      # front face of the second sphere
           [x, y, -1.4 - h2],      # far side of the second
           [x, y, -3.0]]           # beyond both
    uv, dep = uv_depth(pts)
    t = G.thickness_at(tmap, uv, dep, bias=1e-4)
    np.testing.assert_allclose(t, [c1, c1, c1 + 2 * h2, c1 + 2 * h2], rtol=0.01)


def test_nested_objects_not_double_counted():
    tmap = make_map([((0.0, 0.0, 0.0), 1.0), ((0.0, 0.0, 0.0), 0.5)])
    uv, dep = uv_depth([[0.0, 0.0, -1.0]])
    np.testing.assert_allclose(G.thickness_at(tmap, uv, dep, bias=1e-4), [2.0], rtol=0.01)


def test_starts_at_zero_at_near_plane_and_is_monotone():
    tmap = make_map([((0.0, 0.0, 0.0), 1.0)])
    z = np.linspace(3.0, -3.0, 61)
    pts = np.stack([np.full_like(z, 0.1), np.zeros_like(z), z], 1)
    uv, dep = uv_depth(pts)
    t = G.thickness_at(tmap, uv, dep)
    assert t[0] == 0.0
    assert np.all(np.diff(t) >= -1e-6)


def test_map_blur_keeps_the_mean():
    tmap = make_map([((0.0, 0.0, 0.0), 1.0), ((0.4, 0.3, -1.5), 0.5)])
    g = (np.arange(120) + 0.5) / 120
    U, V = np.meshgrid(g, g)
    uv = np.stack([U.ravel(), V.ravel()], 1)
    dep = np.full(uv.shape[0], 20.0)  # beyond everything: the full thickness field
    sharp = G.thickness_at(tmap, uv, dep)
    soft = G.thickness_at(tmap, uv, dep, blur=8.0, taps=5)  # 8 texels
    np.testing.assert_allclose(soft.mean(), sharp.mean(), rtol=0.01)
    assert soft.max() < sharp.max()          # and it does blur
    assert np.std(np.diff(soft.reshape(120, 120), axis=1)) < np.std(np.diff(sharp.reshape(120, 120), axis=1))


def test_bad_layers_raise():
    with pytest.raises(LookdevError):
        G.build_thickness_map(np.array([[[2.0]], [[1.0]]]), np.array([[[True]], [[False]]]))
    with pytest.raises(LookdevError):
        G.peel_layers(lambda floor: (np.full((2, 2), np.inf), np.zeros((2, 2), bool)), 4)


def test_attenuation_values_and_safety():
    fall = jnp.array([0.1, 0.35, 1.1])
    t = jnp.array([0.0, 1.0, 3.0, -0.5])
    a = np.asarray(G.attenuation(fall, t))
    np.testing.assert_allclose(a[0], 1.0)
    np.testing.assert_allclose(a[1], np.exp(-np.array([0.1, 0.35, 1.1])), rtol=1e-6)
    np.testing.assert_allclose(a[3], 1.0)     # negative thickness counts as 0
    assert np.all(a[2] < a[1])
    # clamp to 1 for a negative falloff
    assert float(jnp.max(G.attenuation(jnp.array([-1.0, 0.0, 1.0]), t))) <= 1.0
    g = jax.grad(lambda f: jnp.sum(G.attenuation(f, t)))(fall)
    assert np.all(np.isfinite(g))
    np.testing.assert_allclose(g, -np.sum(np.maximum(np.asarray(t), 0)[:, None]
                                          * np.exp(-np.outer(np.maximum(np.asarray(t), 0), np.asarray(fall))), 0),
                               rtol=1e-5)


def test_attenuation_check_grads():
    t = jnp.linspace(0.0, 4.0, 9)
    f = lambda fall: jnp.sum(G.attenuation(fall, t) * jnp.array([1.0, 2.0, 3.0]))
    check_grads(f, (jnp.array([0.1, 0.35, 1.1]),), order=1, modes=["rev"], eps=1e-3,
                rtol=2e-2, atol=2e-2)


def test_gummi_irradiance_lights_far_side_only():
    l = np.array([0.0, 0.0, 1.0], np.float32)
    n = np.array([[0, 0, 1], [1, 0, 0], [0, 0, -1]], np.float32)
    E = np.asarray(G.gummi_irradiance(n, l, jnp.array([2.0, 2.0, 2.0]), jnp.zeros(3),
                                      jnp.zeros(3), 0.5))
    np.testing.assert_allclose(E[:, 0], [0.0, 0.5, 1.0], atol=1e-7)


def test_light_frame_maps_points_into_the_map():
    pts = np.random.default_rng(0).uniform(-1, 1, (200, 3))
    fr = G.light_frame((4.0, 3.0, 2.0), (0.0, 0.0, 0.0), (0.0, 1.0, 0.0), pts, (32, 48))
    uv, dep = fr.uv_depth(pts)
    assert np.all((uv >= 0) & (uv <= 1)) and np.all(dep >= 0)
    assert np.all(dep <= fr.far - fr.near)
    tl = fr.to_light
    np.testing.assert_allclose(tl, np.array([4.0, 3.0, 2.0]) / np.linalg.norm([4.0, 3.0, 2.0]),
                               atol=1e-6)
    # NDC depth of the clip transform agrees with uv_depth's distance
    c = fr.clip(pts)
    np.testing.assert_allclose(fr.ndc_to_distance(c[:, 2] / c[:, 3]), dep, atol=1e-4)


def test_raster_thickness_map_of_an_icosphere():
    import trimesh

    from lookdev.geometry.scene import scene_from_arrays

    m = trimesh.creation.icosphere(subdivisions=3, radius=1.0)
    V = np.asarray(m.vertices, np.float32)
    F = np.asarray(m.faces, np.int32)[:, ::-1]  # inward winding: fixed by the signed volume
    scene = scene_from_arrays([("ball", V, F)])
    light = SimpleNamespace(kind="rect", position=(0.0, 0.0, 5.0), look_at=(0.0, 0.0, 0.0),
                            up=(0.0, 1.0, 0.0), size=(1.0, 1.0), color=(1, 1, 1), intensity=1.0)
    tmap = G.thickness_map_for_light(light, scene, res=48, layers=4)
    pts = np.array([[0, 0, -1.0], [0.5, 0, -np.sqrt(0.75)], [0.3, 0.2, 0.0], [0.2, 0.0, np.sqrt(0.96)]])
    nrm = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    t = G.thickness_at(tmap, pts, normals=nrm)
    np.testing.assert_allclose(t[:2], [2.0, 2 * np.sqrt(0.75)], rtol=0.02)  # far side
    # an inner point (no normal facing): plain lookup
    np.testing.assert_allclose(G.thickness_at(tmap, pts[2:3]), [np.sqrt(0.87)], rtol=0.02)
    assert t[3] == 0.0  # the lit face, with the signed texel bias
    e = G.gummi_light(light, pts, pts / np.linalg.norm(pts, axis=1, keepdims=True))
    assert e[0, 0] > 0 and e[3, 0] < 0.1 * e[0, 0]

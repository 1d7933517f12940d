"""Tests for lookdev.cards: mirror geometry, edge softness, Fresnel, lobes, cards from lights."""
import os
from types import SimpleNamespace

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np
from jax.test_util import check_grads

from lookdev.shading import cards as C

# Pinhole camera at (0,0,CZ) looking down -z at the plane z = 0 (normal +z), 64 x 64 pixels.
CZ, TAN, RES = 10.0, 0.4, 64


def plane_view(res=RES):
    j = (np.arange(res) + 0.5) / res * 2 - 1
    X, Y = np.meshgrid(j * TAN, -j * TAN)  # row 0 = top = +y
    d = np.stack([X, Y, -np.ones_like(X)], -1).reshape(-1, 3)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    t = CZ / -d[:, 2]
    p = np.array([0, 0, CZ]) + t[:, None] * d
    n = np.tile([0.0, 0.0, 1.0], (len(p), 1))
    return p.astype(np.float32), n.astype(np.float32), (-d).astype(np.float32)


def to_pixel(xp, yp):
    """Plane point -> continuous pixel (col, row) index of the pixel centre grid."""
    xn, yn = xp / (CZ * TAN), yp / (CZ * TAN)
    return (xn + 1) / 2 * RES - 0.5, (1 - yn) / 2 * RES - 0.5


def test_mirrored_rect_has_predicted_size_and_place():
    centre, (w, h), height = np.array([1.0, 0.5, 4.0]), (2.0, 1.2), 4.0
    card = C.make_card("rect", centre, (0, 0, -1), (0, 1, 0), (w, h), (1, 1, 1))
    p, n, v = plane_view()
    img = np.asarray(C.card_reflection([card], p, n, v, 1.0, 0.0, 1.5)).reshape(RES, RES, 3)
    mask = img[..., 0] > 0.5 * img[..., 0].max()
    rows, cols = np.nonzero(mask)
    # mirror the card in the plane (z -> -z) and project its corners through the pinhole
    s = CZ / (CZ + height)
    x0, x1 = (centre[0] - w / 2) * s, (centre[0] + w / 2) * s
    y0, y1 = (centre[1] - h / 2) * s, (centre[1] + h / 2) * s
    c0, r1 = to_pixel(x0, y0)
    c1, r0 = to_pixel(x1, y1)
    assert abs(cols.min() - np.ceil(c0)) <= 1 and abs(cols.max() - np.floor(c1)) <= 1
    assert abs(rows.min() - np.ceil(r0)) <= 1 and abs(rows.max() - np.floor(r1)) <= 1
    # it is a filled rectangle
    assert mask.sum() >= 0.9 * (cols.max() - cols.min() + 1) * (rows.max() - rows.min() + 1)
    # neutral colour and Fresnel-weighted level (near normal incidence)
    assert np.allclose(img[mask][:, 0], img[mask][:, 1]) and np.allclose(img[mask][:, 0], img[mask][:, 2])
    np.testing.assert_allclose(img[mask][:, 0].max(), ((1.5 - 1) / 2.5) ** 2, rtol=0.02)


def edge_profile(softness, size=2.0):
    """Mask along rays crossing a disk card's edge: returns (offsets, mask)."""
    card = C.make_card("rect", (0, 0, 5.0), (0, 0, -1), (0, 1, 0), (size, size), (1, 1, 1))
    xs = np.linspace(0, 2 * size, 4001, dtype=np.float32)
    p = np.stack([xs, np.zeros_like(xs), np.zeros_like(xs)], 1)
    r = np.tile(np.array([[0, 0, 1.0]], np.float32), (len(xs), 1))
    m = np.asarray(C.card_radiance(card, p, r, softness))[:, 0]
    return xs, m


def ramp_width(xs, m):
    inside = (m > 0.1) & (m < 0.9)
    return inside.sum() * (xs[1] - xs[0])


def half_point(xs, m):
    return xs[np.argmin(np.abs(m - 0.5))]


def test_softness_widens_the_ramp_monotonically():
    widths = [ramp_width(*edge_profile(s)) for s in (0.0, 0.05, 0.1, 0.2, 0.4)]
    assert widths[0] <= 0.002
    assert all(b > a for a, b in zip(widths, widths[1:]))
    # linear in softness: width(0.4) ~ 2 x width(0.2)
    np.testing.assert_allclose(widths[4] / widths[3], 2.0, rtol=0.05)


def test_size_and_softness_are_independent():
    # the 50 % contour stays on the edge whatever the softness
    for s in (0.0, 0.1, 0.3, 0.6):
        xs, m = edge_profile(s, size=2.0)
        assert abs(half_point(xs, m) - 1.0) < 0.01, s
    # at fixed softness the ramp scales with the card, the half point moves with the size
    xs1, m1 = edge_profile(0.2, size=1.0)
    xs2, m2 = edge_profile(0.2, size=2.0)
    np.testing.assert_allclose(ramp_width(xs2, m2) / ramp_width(xs1, m1), 2.0, rtol=0.05)
    assert abs(half_point(xs1, m1) - 0.5) < 0.01 and abs(half_point(xs2, m2) - 1.0) < 0.01


def test_fresnel_normal_incidence_and_limits():
    for n in (1.0, 1.33, 1.5, 2.0):
        np.testing.assert_allclose(C.fresnel(1.0, n), ((n - 1) / (n + 1)) ** 2, rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(C.fresnel_schlick(1.0, n), ((n - 1) / (n + 1)) ** 2, rtol=1e-5, atol=1e-7)
    c = jnp.linspace(0.01, 1.0, 50)
    F = np.asarray(C.fresnel(c, 1.33))
    assert np.all(np.diff(F) < 0) and F[0] > 0.8   # rises to grazing
    assert float(C.fresnel(0.1, 0.7)) == 1.0       # total internal reflection


def test_shapes_hit_tests_and_front_only():
    p = np.zeros((4, 3), np.float32)
    sph = C.make_card("sphere", (0, 0, 5.0), size=(1.0, 1.0))
    r = np.array([[0, 0, 1.0], [0.1, 0, 1.0], [0.3, 0, 1.0], [0, 0, -1.0]], np.float32)
    r /= np.linalg.norm(r, axis=1, keepdims=True)
    m = np.asarray(C.card_radiance(sph, p, r, 0.0))[:, 0]
    # closest approach: 5 sin(atan(0.1)) = 0.4975 < 1 hit; 5 sin(atan(.3)) = 1.437 > 1 miss
    np.testing.assert_array_equal(m, [1.0, 1.0, 0.0, 0.0])
    disk = C.make_card("disk", (0, 0, 5.0), (0, 0, -1), (0, 1, 0), (1.0, 1.0))
    m = np.asarray(C.card_radiance(disk, p, r, 0.0))[:, 0]
    np.testing.assert_array_equal(m, [1.0, 1.0, 0.0, 0.0])   # 5*0.3 = 1.5 > 1; behind: 0
    back = C.make_card("disk", (0, 0, 5.0), (0, 0, 1), (0, 1, 0), (1.0, 1.0))
    assert float(jnp.max(C.card_radiance(back, p, r, 0.0))) == 0.0  # back face
    dome = C.make_card("dome", up=(0, 0, 1), size=(np.radians(30),))
    d = np.array([[0, 0, 1.0], [np.sin(np.radians(25)), 0, np.cos(np.radians(25))],
                  [np.sin(np.radians(35)), 0, np.cos(np.radians(35))], [0, 0, -1.0]], np.float32)
    m = np.asarray(C.card_radiance(dome, p, d, 0.0))[:, 0]
    np.testing.assert_array_equal(m, [1.0, 1.0, 0.0, 0.0])


def test_image_and_pattern_modulate():
    img = np.zeros((2, 2, 3), np.float32)
    img[:, 1] = 1.0  # right half bright
    card = C.make_card("rect", (0, 0, 5.0), (0, 0, -1), (0, 1, 0), (2.0, 2.0), (2, 2, 2), image=img)
    p = np.array([[-0.6, 0, 0], [0.6, 0, 0]], np.float32)
    r = np.tile(np.array([[0, 0, 1.0]], np.float32), (2, 1))
    L = np.asarray(C.card_radiance(card, p, r, 0.0))[:, 0]
    # right = normal x up = (0,0,-1) x (0,1,0) = (1,0,0): u grows with +x
    assert L[1] > 1.5 and L[0] < 0.5
    pat = C.make_card("rect", (0, 0, 5.0), (0, 0, -1), (0, 1, 0), (2.0, 2.0), (1, 1, 1),
                      pattern=(4.0, 0.5, 3))
    xs = np.linspace(-0.9, 0.9, 400, dtype=np.float32)
    q = np.stack([xs, 0.3 * np.ones_like(xs), np.zeros_like(xs)], 1)
    m = np.asarray(C.card_radiance(pat, q, np.tile([[0, 0, 1.0]], (400, 1)).astype(np.float32), 0.0))[:, 0]
    assert m.min() < 0.1 and m.max() > 0.9  # broken up


def test_card_reflection_gradients():
    card = C.make_card("rect", (0, 0, 5.0), (0, 0, -1), (0, 1, 0), (2.0, 2.0), (1, 1, 1))
    xs = np.linspace(0.3, 1.7, 40, dtype=np.float32)
    p = np.stack([xs, 0.1 * np.ones_like(xs), np.zeros_like(xs)], 1)
    n = np.tile(np.array([[0, 0, 1.0]], np.float32), (40, 1))
    v = np.tile(np.array([[0, 0, 1.0]], np.float32), (40, 1))
    f = lambda st, so, ior: jnp.sum(C.card_reflection([card], p, n, v, st, so, ior))
    check_grads(f, (jnp.float32(0.8), jnp.float32(0.3), jnp.float32(1.4)), order=1,
                modes=["rev"], eps=1e-3, rtol=3e-2, atol=3e-2)
    g = jax.grad(f, argnums=(0, 1, 2))(jnp.float32(1.0), jnp.float32(0.0), jnp.float32(1.33))
    assert all(np.isfinite(float(x)) for x in g)
    # per-point parameters
    out = C.card_reflection([card], p, n, v, jnp.ones(40), jnp.full(40, 0.2), jnp.full(40, 1.33))
    assert out.shape == (40, 3)


def test_specular_peak_matches_ggx_formula():
    n = np.array([[0, 0, 1.0]], np.float32)
    l = np.array([[[0, 0, 1.0]]], np.float32)
    E = np.array([[[2.0, 2.0, 2.0]]], np.float32)
    a = 0.1
    out = np.asarray(C.specular(n, n, l, E, 0.5, a))
    np.testing.assert_allclose(out[0, 0], 0.5 * 2.0 / (np.pi * a * a) * 0.25, rtol=1e-4)
    # off the mirror direction it falls off; below the horizon it is 0
    l2 = np.array([[[np.sin(0.6), 0, np.cos(0.6)]], [[0, 0, -1.0]]], np.float32)
    out2 = np.asarray(C.specular(np.repeat(n, 2, 0), np.repeat(n, 2, 0), l2, np.repeat(E, 2, 0), 0.5, a))
    assert out2[0, 0] < 0.05 * out[0, 0] and out2[1, 0] == 0.0
    g = jax.grad(lambda s, r: jnp.sum(C.specular(n, n, l, E, s, r, 1.33)), argnums=(0, 1))(0.5, 0.05)
    assert all(np.isfinite(float(x)) for x in g)


def test_coat_layers_with_energy_attenuation():
    card = C.make_card("rect", (0, 0, 5.0), (0, 0, -1), (0, 1, 0), (2.0, 2.0), (1, 1, 1))
    p = np.array([[0, 0, 0], [5, 0, 0]], np.float32)
    n = np.tile(np.array([[0, 0, 1.0]], np.float32), (2, 1))
    base = jnp.full((2, 3), 0.5)
    np.testing.assert_allclose(C.coat([card], p, n, n, base, 0.0, 0.1, 1.5), base)
    out = np.asarray(C.coat([card], p, n, n, base, 1.0, 0.0, 1.5))
    F = 0.04
    np.testing.assert_allclose(out[0], 0.5 * (1 - F) + F, rtol=1e-4)   # sees the card
    np.testing.assert_allclose(out[1], 0.5 * (1 - F), rtol=1e-4)       # misses it


def test_cards_from_lights():
    rect = SimpleNamespace(kind="rect", position=(0, 0, 10.0), look_at=(0, 0, 0), up=(0, 1, 0),
                           size=(3.0, 2.0), color=(1, 0.5, 0.5), intensity=4.0, extras={})
    sph = {"kind": "sphere", "position": (5.0, 0, 0), "size": [0.5], "color": (1, 1, 1),
           "intensity": 2.0}
    off = SimpleNamespace(kind="rect", position=(0, 0, 10.0), look_at=(0, 0, 0), up=(0, 1, 0),
                          size=(3.0, 2.0), color=(1, 1, 1), intensity=1.0, extras={"card": False})
    off2 = dict(sph, card=False)
    pt = SimpleNamespace(kind="point", position=(1, 1, 1), color=(1, 1, 1), intensity=1.0)
    cards = C.cards_from_lights([rect, sph, off, off2, pt])
    assert [c.shape for c in cards] == ["rect", "sphere"]
    r = cards[0]
    np.testing.assert_allclose(r.centre, [0, 0, 10])
    np.testing.assert_allclose(r.normal, [0, 0, -1])
    np.testing.assert_allclose(r.size, [3, 2])
    np.testing.assert_allclose(r.radiance, [4, 2, 2])
    np.testing.assert_allclose(cards[1].size, [0.5, 0.5])
    # a camera at the light's position drops its card
    photo = SimpleNamespace(lights=[rect, sph], cards=(), camera=SimpleNamespace(position=(0, 0, 10.0)))
    assert [c.shape for c in C.cards_for_photo(photo)] == ["sphere"]
    # cards work inside jit as a pytree
    f = jax.jit(lambda cs, s: C.card_reflection(cs, jnp.zeros((1, 3)), jnp.array([[0, 0, 1.0]]),
                                                jnp.array([[0, 0, 1.0]]), 1.0, s, 1.5))
    assert f(cards, 0.1).shape == (1, 3)

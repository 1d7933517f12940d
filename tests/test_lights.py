"""Direct lighting and shadows (lookdev.lights / shadows / scene) against independent truth:
closed-form irradiance, brute-force quadrature over the emitters, ray casting in numpy."""
from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np
import pytest
import trimesh

from lookdev.geometry import lights, scene as sc, shadows
from lookdev.io.errors import LookdevError

Q = lights.Quality(shadow_res=256, area_samples=16, dome_dirs=128, dome_res=96, pcf=3)


def _plane(half=40.0, y=0.0):
    v = np.array([[-half, y, -half], [half, y, -half], [half, y, half], [-half, y, half]], np.float32)
    f = np.array([[0, 2, 1], [0, 3, 2]], np.int32)  # normal +y
    return v, f


def _ball(r, c, sub=3):
    m = trimesh.creation.icosphere(subdivisions=sub, radius=r)
    return np.asarray(m.vertices) + np.asarray(c), np.asarray(m.faces)


def _plane_points(xs, zs, y=0.0):
    X, Z = np.meshgrid(xs, zs)
    p = np.stack([X.ravel(), np.full(X.size, y), Z.ravel()], 1)
    n = np.tile([0.0, 1.0, 0.0], (len(p), 1))
    return p, n


def _ray_hits_sphere(o, d, c, r, tmax):
    """o (N,3), d (N,M,3) unit -> (N,M) bool segment [0, tmax] hits the sphere."""
    oc = o[:, None, :] - c
    b = np.einsum("nmc,nmc->nm", oc, d)
    cc = np.einsum("nmc,nmc->nm", oc, oc) - r * r
    disc = b * b - cc
    t = -b - np.sqrt(np.maximum(disc, 0))
    return (disc > 0) & (t > 0) & (t < tmax)


def _rect_truth(light, p, n, occ=None, m=200):
    """Brute-force irradiance per unit radiance from a rect light (midpoint quadrature)."""
    c, ln, r, u, hw, hh = lights.rect_frame(light)
    s = (np.arange(m) + 0.5) / m * 2 - 1
    X, Y = np.meshgrid(s * hw, s * hh)
    q = c + X.reshape(-1, 1) * r + Y.reshape(-1, 1) * u           # (M,3)
    v = q[None] - p[:, None]                                       # (N,M,3)
    d = np.linalg.norm(v, axis=2)
    w = v / d[..., None]
    cp = np.maximum(np.einsum("nmc,nc->nm", w, n), 0)
    cl = np.maximum(-(w @ ln), 0)
    g = cp * cl / d ** 2
    if occ is not None:
        g = g * ~_ray_hits_sphere(p, w, occ[0], occ[1], d)
    return g.sum(1) * (4 * hw * hh) / (m * m)


# ----------------------------------------------------------------------------- unoccluded formulas

def test_rect_form_factor_matches_quadrature_incl_horizon_clipping():
    L = NS(kind="rect", position=(0, 10, 0), look_at=(0, 0, 0), up=(0, 0, 1), size=(8, 4),
           color=(1, 1, 1), intensity=1.0)
    p = np.array([[0, 0, 0], [3, 1, 2], [5, 9, 0], [1, 2, -1], [6, 8, 3], [0, 11, 0], [2, 10, 1]], float)
    n = np.array([[0, 1, 0], [.3, .9, .1], [-1, 0, 0], [0, .2, 1], [0, .6, -.8], [0, -1, 0], [1, 0, 0]], float)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    truth = _rect_truth(L, p, n, m=600)
    got = lights.unshadowed_irradiance(L, p, n)[:, 0]
    # points 2, 4 see the light partly below their horizon; 5 is behind the one-sided emitter;
    # 6 lies in the light's plane (sees only its edge)
    assert truth[5] == 0 and got[5] == 0
    np.testing.assert_allclose(got, truth, rtol=2e-4, atol=1e-6)


def test_sphere_light_matches_quadrature_incl_horizon():
    cen, R = np.array([0, 5.0, 0]), 2.0
    L = NS(kind="sphere", position=tuple(cen), size=(R,), color=(0.5, 1, 2), intensity=3.0)
    p = np.array([[0, 0, 0], [4, 4.5, 0], [3, 5, 0], [0, 5, 2.5], [1, 1, 1], [3, 5, 0]], float)
    n = np.array([[0, 1, 0], [0, 1, 0], [0, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 0]], float)
    m = 600
    th = (np.arange(m) + 0.5) / m * np.pi
    ph = (np.arange(2 * m) + 0.5) / (2 * m) * 2 * np.pi
    T, P = np.meshgrid(th, ph)
    ns = np.stack([np.sin(T) * np.cos(P), np.cos(T), np.sin(T) * np.sin(P)], -1).reshape(-1, 3)
    dA = (R * R * np.sin(T) * (np.pi / m) ** 2).reshape(-1)
    truth = []
    for pi, ni in zip(p, n):
        v = cen + R * ns - pi
        d = np.linalg.norm(v, axis=1)
        truth.append(np.sum(np.maximum(v @ ni, 0) / d * np.maximum(-(v * ns).sum(1), 0) / d / d ** 2 * dA))
    got = lights.unshadowed_irradiance(L, p, n)
    np.testing.assert_allclose(got, np.array(truth)[:, None] * [1.5, 3, 6], rtol=5e-4, atol=1e-7)


# ----------------------------------------------------------------------------- shadows

def test_distant_light_on_sphere_lit_exact_dark_zero():
    v, f = _ball(10.0, (0, 0, 0))
    S = sc.scene_from_arrays([("ball", v, f)])
    d = np.array([1.0, -2.0, 0.5])
    d /= np.linalg.norm(d)
    L = NS(kind="distant", direction=tuple(d), color=(1, 0.5, 0.25), intensity=2.0)
    p, n, _ = sc.surface_samples(S.objects[0], n=3000)
    E = lights.irradiance(L, p, n, S, Q)
    cos = -(n @ d)
    np.testing.assert_allclose(E[cos > 0.1], 2.0 * cos[cos > 0.1, None] * [1, 0.5, 0.25], rtol=0.02)
    assert np.all(E[cos <= 0] == 0)
    lit = cos > 0
    assert E[lit, 0].sum() / (2.0 * cos[lit].sum()) > 0.99   # no acne on the lit side


def _sun_over_ball(direction, ball_y, half, n):
    """A distant light along ``direction`` over a r = 5 ball centred at (0, ball_y, 0): the
    light, the analytic centre of its shadow ellipse on y = 0, plane points (n x n, +-half
    around it) with normals, the ellipse area pi r^2 / cos(theta) and one grid cell's area."""
    d = np.asarray(direction, float) / np.linalg.norm(direction)
    L = NS(kind="distant", direction=tuple(d), color=(1, 1, 1), intensity=1.0)
    centre = np.array([0, ball_y, 0]) + d * (ball_y / -d[1])
    grid = np.linspace(-half, half, n)
    p, nrm = _plane_points(centre[0] + grid, centre[2] + grid)
    return L, d, centre, p, nrm, np.pi * 25.0 / abs(d[1]), (2 * half / (n - 1)) ** 2


def test_sphere_shadow_on_plane_at_analytic_position():
    vb, fb = _ball(5.0, (0, 20, 0))
    vp, fp = _plane(40.0)
    S = sc.scene_from_arrays([("plane", vp, fp), ("ball", vb, fb)])
    L, d, centre, p, n, ellipse, cell = _sun_over_ball((1.0, -2.0, 0.5), 20.0, 12.0, 97)
    E = lights.irradiance(L, p, n, S, Q)[:, 0]
    E0 = -d[1]
    dark = E < 0.5 * E0
    area = dark.sum() * cell
    assert abs(area / ellipse - 1) < 0.08
    np.testing.assert_allclose(p[dark].mean(0), centre, atol=0.3)
    # umbra core fully dark, outside the shadow exactly lit (plane does not shadow itself)
    far = np.linalg.norm(p - centre, axis=1) > 9.5
    assert np.all(E[far] == pytest.approx(E0, rel=1e-5))
    assert E[np.argmin(np.linalg.norm(p - centre, axis=1))] < 1e-6


@pytest.mark.parametrize("focus", [True, False])
def test_small_food_on_a_big_board_keeps_a_sharp_shadow(focus, monkeypatch):
    """A 10 mm ball resting on a 400 mm board under the sun: with maps fitted to the food
    (lights.focus_box) the contact shadow matches the analytic ellipse; with one map for the
    whole board (2.2 mm texels) it does not, and the ball's lit side self-shadows."""
    if not focus:
        monkeypatch.setattr(lights, "FOCUS_RATIO", 0.0)
    vb, fb = _ball(5.0, (0, 5, 0), sub=4)
    vp, fp = _plane(200.0)
    S = sc.scene_from_arrays([("board", vp, fp), ("ball", vb, fb)], closed=[False, True])
    assert (lights.focus_box(S) is not None) == focus
    L, d, centre, p, n, ellipse, cell = _sun_over_ball((0.6, -1.0, 0.3), 5.0, 9.0, 121)
    lights.clear_cache()
    E = lights.irradiance(L, p, n, S, "draft")[:, 0]
    dark = E < 0.5 * -d[1]
    area = dark.sum() * cell
    nb = np.asarray(vb - np.array([0, 5, 0])) / 5.0
    lit = nb @ -d > 0.3
    vis = lights.visibility(L, vb[lit], nb[lit], S, "draft")
    err = abs(area / ellipse - 1)
    if focus:
        assert err < 0.08 and vis.min() > 0.99, (err, vis.min())
    else:   # why the focus maps exist: the board-wide map misses the contact shadow or self-shadows
        assert err > 0.08 or vis.min() < 0.99, (err, vis.min())
    lights.clear_cache()


def test_point_light_inverse_square_and_cube_map_shadow():
    # light inside the scene box's footprint, close to a wide plane -> cube map path
    vb, fb = _ball(3.0, (0, 8, 0))
    vp, fp = _plane(40.0)
    S = sc.scene_from_arrays([("plane", vp, fp), ("ball", vb, fb)])
    I = 500.0
    L = NS(kind="point", position=(0, 15, 0), color=(1, 1, 1), intensity=I)
    ls = lights.light_shadows(L, S, Q)
    assert ls.maps[0].cube
    rad = np.linspace(0, 30, 61)
    ang = np.linspace(0, 2 * np.pi, 12, endpoint=False)
    R_, A_ = np.meshgrid(rad, ang)
    p = np.stack([(R_ * np.cos(A_)).ravel(), np.zeros(R_.size), (R_ * np.sin(A_)).ravel()], 1)
    n = np.tile([0.0, 1.0, 0.0], (len(p), 1))
    E = lights.irradiance(L, p, n, S, Q)[:, 0]
    r = np.linalg.norm(p, axis=1)
    truth = I * 15.0 / (r ** 2 + 225.0) ** 1.5                    # I cos / d^2
    shadow_r = 15.0 * np.tan(np.arcsin(3.0 / 7.0))                # cone tangent to the ball
    np.testing.assert_allclose(E[r > shadow_r + 1.5], truth[r > shadow_r + 1.5], rtol=1e-5)
    assert np.all(E[r < shadow_r - 1.5] < 0.02 * truth[r < shadow_r - 1.5])


def test_point_light_single_frustum_no_acne_on_sphere():
    v, f = _ball(10.0, (0, 0, 0))
    S = sc.scene_from_arrays([("ball", v, f)])
    L = NS(kind="point", position=(30, 40, 20), color=(1, 1, 1), intensity=1e3)
    assert not lights.light_shadows(L, S, Q).maps[0].cube
    p, n, _ = sc.surface_samples(S.objects[0], n=3000)
    E = lights.irradiance(L, p, n, S, Q)[:, 0]
    E0 = lights.unshadowed_irradiance(L, p, n)[:, 0]
    big = E0 > 0.1 * E0.max()
    assert np.all(E[big] >= 0.98 * E0[big])
    assert E.sum() / E0.sum() > 0.99


def test_coarse_mesh_facets_facing_the_light_never_self_shadow():
    # 80-triangle sphere: smooth normals differ from the facets by up to ~20 degrees; the
    # receiver plane must follow the facets (inferred from the scene, or passed explicitly)
    v, f = _ball(10.0, (0, 0, 0), sub=1)
    S = sc.scene_from_arrays([("ball", v, f)])
    p, n, _, face, _, g = sc.surface_samples(S.objects[0], n=3000, return_faces=True)
    np.testing.assert_allclose(lights.infer_geo_normals(S, p, n), g, atol=1e-5)
    np.testing.assert_allclose(g, sc.face_normals(v, f)[face], atol=1e-6)
    for L in (NS(kind="distant", direction=(0.4, -0.8, 0.2), color=(1, 1, 1), intensity=1.0),
              NS(kind="point", position=(30, 40, 20), color=(1, 1, 1), intensity=1e3)):
        E = lights.irradiance(L, p, n, S, Q)[:, 0]
        E_geo = lights.irradiance(L, p, n, S, Q, geo_normals=g)[:, 0]
        E0 = lights.unshadowed_irradiance(L, p, n)[:, 0]
        facing = lights.unshadowed_irradiance(L, p, g)[:, 0] > 0   # the facet itself faces the light
        np.testing.assert_array_equal(E[facing], E0[facing])
        np.testing.assert_array_equal(E, E_geo)


def test_rect_light_no_acne_on_convex_sphere_and_soft_shadow_vs_raycast():
    v, f = _ball(10.0, (0, 0, 0))
    S = sc.scene_from_arrays([("ball", v, f)])
    L = NS(kind="rect", position=(30, 40, 20), look_at=(0, 0, 0), up=(0, 1, 0), size=(20, 10),
           color=(1, 1, 1), intensity=2.0)
    p, n, _, _, _, g = sc.surface_samples(S.objects[0], n=2000, return_faces=True)
    E = lights.irradiance(L, p, n, S, Q)[:, 0]
    E0 = lights.unshadowed_irradiance(L, p, n)[:, 0]
    # a facet that sees the whole emitter above its plane is never occluded (convex ball);
    # facets cut by the light's horizon near the terminator are partly, truly, self-shadowed
    whole = np.all(np.einsum("nkc,nc->nk", lights.rect_corners(L)[None] - p[:, None], g) > 0, axis=1)
    assert whole.sum() > 500
    np.testing.assert_allclose(E[whole], E0[whole], rtol=0.02)
    assert E.sum() / E0.sum() > 0.99

    # soft shadow of a ball on a plane vs brute-force ray-cast quadrature over the rect
    vb, fb = _ball(4.0, (0, 12, 0), sub=4)
    vp, fp = _plane(40.0)
    S2 = sc.scene_from_arrays([("plane", vp, fp), ("ball", vb, fb)])
    L2 = NS(kind="rect", position=(0, 30, 0), look_at=(0, 0, 0), up=(0, 0, 1), size=(16, 16),
            color=(1, 1, 1), intensity=1.0)
    p2, n2 = _plane_points(np.linspace(0, 20, 21), [0.0])
    got = lights.irradiance(L2, p2, n2, S2, Q)[:, 0]
    truth = _rect_truth(L2, p2, n2, occ=(np.array([0, 12.0, 0]), 4.0), m=120)
    free = _rect_truth(L2, p2, n2, m=120)
    assert truth.min() < 0.5 * free.max() and np.any((truth > 0.1 * free) & (truth < 0.9 * free))
    np.testing.assert_allclose(got, truth, atol=0.06 * free.max())


def test_dome_open_plane_is_pi_L_and_occluders_darken():
    vp, fp = _plane(40.0)
    Lc = (0.2, 0.4, 0.8)
    L = NS(kind="dome", color=Lc, intensity=1.5)
    S = sc.scene_from_arrays([("plane", vp, fp)])
    p, n = _plane_points(np.linspace(-30, 30, 7), np.linspace(-30, 30, 7))
    E = lights.irradiance(L, p, n, S, Q)
    np.testing.assert_allclose(E, np.pi * 1.5 * np.tile(Lc, (len(p), 1)), rtol=1e-5)

    # closed square slab (half size a) floating at height h over the plane: a point below it
    # loses the slab's form factor F = 4 * (1/2pi)[2 A/sqrt(1+A^2) atan(A/sqrt(1+A^2))], A = a/h
    a, h = 8.0, 8.0
    slab = trimesh.creation.box(extents=(2 * a, 0.5, 2 * a))
    vs = np.asarray(slab.vertices) + [0, h + 0.25, 0]
    S2 = sc.scene_from_arrays([("plane", vp, fp), ("slab", vs, np.asarray(slab.faces))])
    assert S2.objects[1].closed and not S2.objects[0].closed
    A = a / h
    s = np.sqrt(1 + A * A)
    F = 4 / (2 * np.pi) * 2 * (A / s) * np.arctan(A / s)
    E2 = lights.irradiance(L, np.array([[0.0, 0, 0]]), np.array([[0.0, 1, 0]]), S2, Q)[0]
    np.testing.assert_allclose(E2 / (np.pi * 1.5 * np.array(Lc)), 1 - F, atol=0.04)

    # a ball resting on the (open) plane: the plane blocks the lower hemisphere of its
    # equator; truth by cosine-weighted ray casting against the finite plane
    vb, fb = _ball(10.0, (0, 10, 0))
    S3 = sc.scene_from_arrays([("plane", vp, fp), ("ball", vb, fb)])
    pe = np.array([[10.0, 10, 0]])
    ne = np.array([[1.0, 0, 0]])
    Ee = lights.irradiance(L, pe, ne, S3, Q)[0, 0] / (np.pi * 1.5 * Lc[0])
    rng = np.random.default_rng(1)
    u1, u2 = rng.random(200000), rng.random(200000)
    rr, ph = np.sqrt(u1), 2 * np.pi * u2
    loc = np.stack([np.sqrt(1 - u1), rr * np.cos(ph), rr * np.sin(ph)], 1)  # about +x
    down = loc[:, 1] < 0
    t = 10.0 / np.maximum(-loc[:, 1], 1e-12)
    hx, hz = 10 + t * loc[:, 0], t * loc[:, 2]
    blocked = down & (np.abs(hx) < 40) & (np.abs(hz) < 40)
    assert abs(Ee - (1 - blocked.mean())) < 0.04
    assert Ee < 0.75


def test_sphere_light_shadow_and_extras_pass_through():
    vb, fb = _ball(4.0, (0, 12, 0))
    vp, fp = _plane(40.0)
    S = sc.scene_from_arrays([("plane", vp, fp), ("ball", vb, fb)])
    L = NS(kind="sphere", position=(0, 30, 0), size=(6.0,), color=(1, 1, 1), intensity=1.0,
           scatter=0.5, gummi=0.0, extras={"foo": 1})
    p, n = _plane_points(np.linspace(0, 20, 11), [0.0])
    E = lights.irradiance(L, p, n, S, Q)[:, 0]
    E0 = lights.unshadowed_irradiance(L, p, n)[:, 0]
    assert E[0] < 0.15 * E0[0]                 # under the ball
    np.testing.assert_allclose(E[-3:], E0[-3:], rtol=1e-5)
    vis = E / E0
    assert np.all(np.diff(vis) >= -0.02)       # visibility rises monotonically out of the shadow
    assert np.any((vis > 0.2) & (vis < 0.8))   # with a penumbra (soft shadow)


def test_numpy_shadow_depth_matches_raster_backend():
    vb, fb = _ball(5.0, (0, 8, 0), sub=2)
    vp, fp = _plane(40.0)
    S = sc.scene_from_arrays([("plane", vp, fp), ("ball", vb, fb)])
    V, F, _ = sc.merged(S)
    maps = [shadows.directional_shadow((0.3, -1, 0.2), V, F, S.bounds, 64),
            shadows.point_shadow((60, 120, 40), V, F, S.bounds, 64).maps[0],
            shadows.point_shadow((0, 20, 0), V, F, S.bounds, 64).maps[3]]   # cube face, down
    for m in maps:
        ref = shadows.depth_map(V, F, m.view, m.proj(), 64, backend="raster")
        assert np.array_equal(np.isfinite(m.depth), np.isfinite(ref)) and np.isfinite(ref).sum() > 500
        fin = np.isfinite(ref)
        np.testing.assert_allclose(m.depth[fin], ref[fin], rtol=1e-5)


# ----------------------------------------------------------------------------- scene assembly

def _write_ply(path, v, f, extra=None, uv=None):
    props = ["x", "y", "z"] + (["u", "v"] if uv is not None else []) + list(extra or {})
    cols = [v[:, 0], v[:, 1], v[:, 2]] + ([uv[:, 0], uv[:, 1]] if uv is not None else []) + \
        [extra[k] for k in (extra or {})]
    lines = ["ply", "format ascii 1.0", f"element vertex {len(v)}"]
    lines += [f"property float {p}" for p in props]
    lines += [f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    lines += [" ".join(f"{c[i]:.9g}" for c in cols) for i in range(len(v))]
    lines += [f"3 {a} {b} {c}" for a, b, c in f]
    path.write_text("\n".join(lines) + "\n")


def test_build_scene_transform_primvars_normals_and_samples(tmp_path):
    box = trimesh.creation.box(extents=(2, 2, 2))
    v, f = np.asarray(box.vertices), np.asarray(box.faces)
    ripeness = np.linspace(0, 1, len(v))
    _write_ply(tmp_path / "box.ply", v, f, extra={"ripeness": ripeness}, uv=v[:, :2] * 0.5 + 0.5)
    pv, pf = _plane(1.0)
    _write_ply(tmp_path / "plate.ply", pv, pf)
    T = np.diag([3.0, 1.0, 1.0, 1.0])
    T[:3, 3] = [10, 0, 0]
    objs = [NS(name="box", mesh="box.ply", material="potato", transform=T),
            NS(name="plate", mesh="plate.ply", material="plate", transform=None)]
    S = sc.build_scene(NS(objects=objs, units="mm", root=tmp_path))
    b = S.objects[0]
    # creases (90 degree box edges) split vertices: 8 corners -> 24 (one per face side)
    assert len(b.vertices) == 24
    world = v * [3, 1, 1] + [10, 0, 0]
    src = np.array([np.argmin(np.linalg.norm(world - x, axis=1)) for x in b.vertices])
    np.testing.assert_allclose(b.vertices, world[src], atol=1e-6)
    np.testing.assert_allclose(b.primvars["ripeness"], ripeness[src], atol=1e-6)
    assert b.uv.shape == (len(b.vertices), 2) and b.closed and not S.objects[1].closed
    assert b.slot == "potato"
    # flat faces stay flat: every normal is an axis direction, pointing out of the box
    assert np.allclose(np.abs(b.normals).max(1), 1.0, atol=1e-6)
    centre = np.array([10.0, 0.0, 0.0])
    assert np.all(np.einsum("nc,nc->n", b.normals, b.vertices - centre) > 0)
    # a smooth mesh keeps area-weighted smooth normals, transformed by the inverse-transpose
    ball = trimesh.creation.icosphere(1)
    bv, bf = np.asarray(ball.vertices), np.asarray(ball.faces)
    _write_ply(tmp_path / "ball.ply", bv, bf)
    Sb = sc.build_scene(NS(objects=[NS(name="ball", mesh="ball.ply", material="p", transform=T)], units="mm",
                           root=tmp_path))
    ob = Sb.objects[0]
    assert len(ob.vertices) == len(bv)
    corner = 0
    fc = bf[np.any(bf == corner, axis=1)]
    no = np.cross(bv[fc[:, 1]] - bv[fc[:, 0]], bv[fc[:, 2]] - bv[fc[:, 0]]).sum(0)
    nn = no * [1 / 3, 1, 1]
    k = int(np.argmin(np.linalg.norm(ob.vertices - (bv[corner] * [3, 1, 1] + [10, 0, 0]), axis=1)))
    np.testing.assert_allclose(ob.normals[k], nn / np.linalg.norm(nn), atol=1e-6)
    np.testing.assert_allclose(S.bounds, [[-1, -1, -1], [13, 1, 1]], atol=1e-6)
    V, F, oi = sc.merged(S)
    assert V.shape == (len(b.vertices) + 4, 3) and F.shape == (len(f) + 2, 3) and F.max() == len(V) - 1
    assert np.all(oi == np.r_[np.zeros(len(f)), np.ones(2)])
    p, n, w = sc.surface_samples(b, n=500)
    assert w.sum() == pytest.approx(2 * (6 * 2 + 6 * 2 + 2 * 2), rel=1e-5)   # stretched box area
    q = (p - [10, 0, 0]) / [3, 1, 1]
    assert np.all(np.isclose(np.abs(q).max(1), 1.0, atol=1e-5))          # on the surface
    p2, _, _ = sc.surface_samples(b, n=500)
    assert np.array_equal(p, p2)                                         # deterministic


def test_build_scene_errors_name_file_and_key(tmp_path):
    (tmp_path / "bad.ply").write_text("this is not a mesh")
    v = np.zeros((3, 3))
    _write_ply(tmp_path / "flat.ply", v, [[0, 1, 2]])
    good = trimesh.creation.box()
    _write_ply(tmp_path / "good.ply", np.asarray(good.vertices), np.asarray(good.faces))
    cases = [("missing.ply", "not found"), ("bad.ply", ""), ("flat.ply", "degenerate")]
    for fname, msg in cases:
        objs = [NS(name="a", mesh="good.ply", material="a", transform=None),
                NS(name="b", mesh="good.ply", material="a", transform=None),
                NS(name="c", mesh=fname, material="a", transform=None)]
        with pytest.raises(LookdevError) as ei:
            sc.build_scene(objs, root=tmp_path)
        assert ei.value.key == "objects[2].mesh" and fname in str(ei.value) and msg in str(ei.value)

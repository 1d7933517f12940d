"""Adaptive supersampling (RenderSettings.adaptive, shading.static.adaptive_on; issue #14).

A pixel on one smooth, evenly lit piece of one object is shaded once at its centre with weight
ss^2; silhouettes, creases, folds and shadow edges keep all ss^2 supersamples. The truth is the
same static built with ``adaptive=False`` (every supersample, what ``final`` did before): the
coverage must be identical, the pixels that keep all supersamples must match to float noise,
and the rest within the second-order error of a centre sample (a small ΔE00).
"""
import dataclasses

import numpy as np
import pytest
import trimesh

from lookdev import shading
from lookdev.extras.synth import SynthObject, SynthPhoto, write_packet
from lookdev.geometry.scene import build_scene
from lookdev.io.packet import load_packet
from lookdev.io.preset import preset_from_dict
from lookdev.shading import static as static_mod
from lookdev.tools.metrics import delta_e2000

H = W = 40
SS = 3
CAM = {"position": [0.0, 30.0, 55.0], "look_at": [0.0, -2.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 40.0}
SUN = {"kind": "distant", "direction": [0.6, -1.0, -0.3], "color": [1.0, 1.0, 1.0], "intensity": 3.0}


def _preset(slot, colour, **extra):
    return preset_from_dict({"format": "lookdev-material/1", "name": slot, "diffuse": {"color": colour}, **extra})


PRESETS = {"food": _preset("food", [0.7, 0.5, 0.3]), "block": _preset("block", [0.3, 0.6, 0.4]),
           "board": _preset("board", [0.5, 0.5, 0.5])}


@pytest.fixture(scope="module")
def scene_packet(tmp_path_factory):
    """A ball and a cube (sharp creases) on an open board, a sun casting both shadows on it."""
    folder = tmp_path_factory.mktemp("adaptive")
    ball = trimesh.creation.icosphere(3, radius=8.0)
    ball.apply_translation([-7.0, 0.0, 0.0])
    cube = trimesh.creation.box(extents=[9.0, 9.0, 9.0])
    cube.apply_translation([9.0, -3.5, 2.0])
    board = trimesh.Trimesh(vertices=[[-40, -8, -40], [40, -8, -40], [40, -8, 40], [-40, -8, 40]],
                            faces=[[0, 2, 1], [0, 3, 2]], process=False)
    write_packet(folder, "adaptive", [SynthObject("ball", ball, "food"), SynthObject("cube", cube, "block"),
                                      SynthObject("board", board, "board")],
                 [SynthPhoto("sun", CAM, [SUN], size=(H, W))])
    pk = load_packet(folder)
    return pk, build_scene(pk)


def _settings(adaptive: bool):
    # final's supersampling and adaptivity, draft's (cheaper) shadow maps: adaptivity does not look at them
    return dataclasses.replace(shading.RenderSettings.named("final"), lights=shading.RenderSettings.named("draft").lights,
                               adaptive=adaptive)


@pytest.fixture(scope="module")
def pair(scene_packet):
    """(full static, its image, adaptive static, its image)."""
    pk, scene = scene_packet
    out = []
    for ad in (False, True):
        st = shading.build_static(pk, scene, pk.photo("sun"), PRESETS, _settings(ad))
        img = np.asarray(shading.shade_jit(shading.preset_params(PRESETS, st, pk.units), st))
        out += [shading.unpadded(st), img]   # the real points, for the per-point checks below
    return tuple(out)


def _points_per_pixel(st):
    return np.bincount(np.asarray(st.pix), minlength=H * W).reshape(H, W)


def test_adaptive_is_on_in_final_and_off_elsewhere():
    fin = shading.RenderSettings.named("final")
    assert fin.ss == SS and static_mod.adaptive_on(fin, frozenset())
    assert not static_mod.adaptive_on(fin, frozenset({"specular"}))      # sharp highlights: every sample
    assert not static_mod.adaptive_on(fin, frozenset({"cards"}))
    assert not static_mod.adaptive_on(shading.RenderSettings.named("draft"), frozenset())   # even ss (fits)
    assert not static_mod.adaptive_on(dataclasses.replace(fin, adaptive=False), frozenset())


def test_fewer_points_same_coverage_close_image(pair):
    full, img_full, ad, img_ad = pair
    assert full.weight is None
    np.testing.assert_array_equal(shading.coverage(ad), shading.coverage(full))
    # each point stands for its share of the pixel's supersamples, so the weights add to the full count
    assert float(np.sum(np.asarray(ad.weight))) == len(full.pix)
    assert len(ad.pix) < 0.5 * len(full.pix)
    cov = shading.coverage(full) > 0
    de = delta_e2000(np.clip(img_full, 0, None), np.clip(img_ad, 0, None))[cov]
    assert de.mean() < 0.05 and de.max() < 1.0, (de.mean(), de.max())


def test_silhouettes_creases_and_shadow_edges_keep_every_sample(pair):
    full, img_full, ad, img_ad = pair
    n_full, n_ad = _points_per_pixel(full), _points_per_pixel(ad)
    cov = shading.coverage(full)
    obj = np.asarray(full.obj)
    pix = np.asarray(full.pix)
    # silhouettes: pixels whose supersamples see two objects (the board fills the frame)
    seen = sum((np.bincount(pix[obj == o], minlength=H * W) > 0).astype(int) for o in range(3)).reshape(H, W)
    edge = seen > 1
    assert edge.sum() > 20 and np.array_equal(n_ad[edge], n_full[edge])
    # the cube's creases: pixels that see two of its faces (face normals 90 degrees apart)
    fn = np.asarray(full.nrm)
    on_cube = obj == 1
    up = np.bincount(pix[on_cube], weights=(fn[on_cube, 1] > 0.9), minlength=H * W).reshape(H, W)
    side = np.bincount(pix[on_cube], weights=(fn[on_cube, 1] < 0.1), minlength=H * W).reshape(H, W)
    crease = (up > 0) & (side > 0) & (cov == 1)
    assert crease.sum() > 3 and np.array_equal(n_ad[crease], n_full[crease])
    # shadow edges on the board: fully covered board pixels whose irradiance jumps against a neighbour
    e = np.asarray(full.e_diffuse).sum(1)
    on_board = np.asarray(full.obj) == 2
    n_b = np.bincount(pix[on_board], minlength=H * W)
    eb = np.bincount(pix[on_board], weights=e[on_board], minlength=H * W) / np.maximum(n_b, 1)
    eb = eb.reshape(H, W)
    whole = (n_b.reshape(H, W) == SS * SS)
    jump = np.zeros((H, W), bool)
    jump[:, :-1] |= np.abs(eb[:, :-1] - eb[:, 1:]) > 0.2 * eb.max()
    jump[:-1] |= np.abs(eb[:-1] - eb[1:]) > 0.2 * eb.max()
    shadow_edge = jump & whole
    assert shadow_edge.sum() > 5 and np.array_equal(n_ad[shadow_edge], n_full[shadow_edge])
    # where every supersample is kept the pixel is the full render's, to float noise
    keep = n_ad == n_full
    np.testing.assert_allclose(img_ad[keep], img_full[keep], rtol=1e-5, atol=1e-6)


def test_smooth_interior_shades_once(pair):
    """The lit, unshadowed board far from every edge is one point per pixel, and exact there:
    a plane under a distant light has constant irradiance (Lambert), so the centre is the mean."""
    full, img_full, ad, img_ad = pair
    n_ad = _points_per_pixel(ad)
    w = np.bincount(np.asarray(ad.pix), weights=np.asarray(ad.weight), minlength=H * W).reshape(H, W)
    single = (n_ad == 1) & (w == SS * SS)
    assert single.sum() > 0.3 * (shading.coverage(full) == 1).sum()
    # pixels whose every full supersample has the same irradiance (no penumbra inside the pixel)
    e, pix = np.asarray(full.e_diffuse).sum(1), np.asarray(full.pix)
    lo, hi = np.full(H * W, np.inf), np.full(H * W, -np.inf)
    np.minimum.at(lo, pix, e), np.maximum.at(hi, pix, e)
    even = (hi - lo <= 1e-6 * hi).reshape(H, W)
    board_single = single & even & (np.bincount(np.asarray(ad.pix), weights=np.asarray(ad.obj) == 2,
                                                minlength=H * W).reshape(H, W) == 1)
    assert board_single.sum() > 50
    np.testing.assert_allclose(img_ad[board_single], img_full[board_single], rtol=2e-5)


def _one_pixel_raster(tilt_deg: float, faces_img: np.ndarray) -> dict:
    """A 1 x 1 pixel raster at ss = 3 (what _camera_raster returns, as _adaptive_split reads it):
    every supersample covered, one object, planar (here constant) view depth; face 0 lies in the
    xy plane, face 1 is tilted by ``tilt_deg`` about the y axis; ``faces_img`` (3, 3) says which
    face each supersample shows."""
    t = np.radians(tilt_deg)
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0],
                  [0, 0, 0], [np.cos(t), 0, -np.sin(t)], [0, 1, 0]], np.float32)
    F = np.array([[0, 1, 2], [3, 4, 5]], np.int32)
    proj = np.eye(4)
    proj[2, 3] = 1.0   # linear depth p23 / (z_ndc + p22) = 1 everywhere: a plane
    tri = faces_img.astype(np.int32).reshape(-1)
    return {"H": 1, "W": 1, "ss": 3, "tri": tri, "n_cov": np.full((1, 1), 9, np.uint16),
            "face_obj": np.zeros(2, np.int32), "V": V, "F": F, "proj": proj, "depth": np.zeros(9, np.float32)}


@pytest.mark.parametrize("tilt, uniform", [(10.0, True), (40.0, False)])
def test_face_normals_split_a_pixel_whose_depth_is_planar(tilt, uniform):
    """The face-normal rule alone (ADAPTIVE_COS, ~25 degrees): the depths of these supersamples fit
    a plane, so only the normals of the faces they show can split the pixel. A supersample on the
    centre's own face agrees with it; the others are compared with the centre's face."""
    img = np.zeros((3, 3), int)
    img[:, 0] = 1                                   # the left column shows the tilted face
    first, weight, rest = static_mod._adaptive_split(_one_pixel_raster(tilt, img))
    if uniform:
        assert first.tolist() == [4] and weight.tolist() == [9.0] and rest.shape == (1, 8)
    else:
        assert sorted(first.tolist()) == list(range(9)) and np.all(weight == 1.0) and rest.shape == (0, 8)
    # the centre on the tilted face instead: the same answer, whichever face the centre shows
    first, weight, _ = static_mod._adaptive_split(_one_pixel_raster(tilt, 1 - img))
    assert (len(first) == 1) == uniform

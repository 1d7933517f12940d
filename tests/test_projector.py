"""The slide-projector light ([[photos.projectors]], issue 18 part 2; lighting chapter section 3).

Against independent truth: the closed-form irradiance of a pinhole whose slide gives pi L on
its z = 1 plane (numbers worked by hand below), the slide's orientation, Mitsuba 3's
``projector`` emitter on a Lambertian board with a ball casting a shadow (mean CIEDE2000 < 1.0
over lit pixels, the style of test_render_mitsuba.py), the per-light scatter / Gummi weights,
a zero projector leaving renders bit-identical, and the loader's errors.
"""
import io
from contextlib import redirect_stderr, redirect_stdout

import numpy as np
import pytest
import trimesh

from lookdev.extras.synth import SynthObject, SynthPhoto, write_packet
from lookdev.geometry import lights as gl
from lookdev.io.errors import LookdevError
from lookdev.io.images import write_exr
from lookdev.io.packet import load_packet
from lookdev.io.preset import preset_from_dict
from lookdev.tools.rendering import RenderCache, render

H = W = 48
ALBEDO = {"food": [0.7, 0.5, 0.3], "board": [0.5, 0.5, 0.5]}
CAM = {"position": [0.0, 28.0, 70.0], "look_at": [0.0, -3.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 32.0}
PROJ = {"position": [30.0, 45.0, 25.0], "look_at": [-2.0, -8.0, 2.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 36.0,
        "image": "slides/checker.exr", "color": [1.0, 0.95, 0.9], "intensity": 5000.0}


def slide(h=16, w=16):
    """(h,w,3) linear: a red-left-to-right, green-top-to-bottom gradient times a 4x4-texel checker."""
    i, j = np.mgrid[0:h, 0:w].astype(np.float32)
    chk = ((i // 4 + j // 4) % 2).astype(np.float32)
    base = np.stack([0.15 + 0.85 * j / (w - 1), 0.15 + 0.85 * i / (h - 1), np.full_like(i, 0.5)], -1)
    return (base * (0.35 + 0.65 * chk)[..., None]).astype(np.float32)


@pytest.fixture(scope="module")
def packet_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("projector")
    (folder / "slides").mkdir()
    write_exr(folder / "slides" / "checker.exr", slide())
    ball = trimesh.creation.icosphere(3, radius=7.0)
    ball.apply_translation([0.0, -3.0, 0.0])
    plane = trimesh.Trimesh(vertices=[[-60, -10, -60], [60, -10, -60], [60, -10, 60], [-60, -10, 60]],
                            faces=[[0, 2, 1], [0, 3, 2]], process=False)
    dark = dict(PROJ, intensity=0.0)
    weighted = dict(PROJ, scatter=0.5, gummi=0.25)
    photos = [SynthPhoto("projected", CAM, [], size=(H, W), extras={"projectors": [PROJ]}),
              SynthPhoto("weighted", CAM, [], size=(H, W), extras={"projectors": [weighted]}),
              # the same photo with a key light, without / with a projector of intensity 0
              SynthPhoto("plain", CAM, [{"kind": "point", "position": [-30.0, 40.0, 40.0], "intensity": 6000.0}],
                         size=(H, W)),
              SynthPhoto("dark", CAM, [{"kind": "point", "position": [-30.0, 40.0, 40.0], "intensity": 6000.0}],
                         size=(H, W), extras={"projectors": [dark]})]
    objs = [SynthObject("ball", ball, "food"), SynthObject("plane", plane, "board")]
    return write_packet(folder, "projector", objs, photos)


def _presets(extra=None):
    return {s: preset_from_dict({"format": "lookdev-material/1", "name": s, "diffuse": {"color": a}, **(extra or {})})
            for s, a in ALBEDO.items()}


# ----------------------------------------------------------------------------- closed form

class _P:
    """A projector at the origin looking down -z, a 4 x 2 slide (w x h), fov_y 90 degrees."""
    kind = "projector"
    position, look_at, up, fov_y_deg = (0.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0), 90.0
    color, intensity, image_size, colorspace = (1.0, 0.5, 0.25), 2.0, (2, 4), "lin_rec709"
    size = direction = None
    scatter = gummi = 1.0


def test_irradiance_closed_form_and_orientation(tmp_path):
    img = np.zeros((2, 4, 3), np.float32)
    img[0, 0] = 1.0          # top-left texel
    img[1, 3] = 3.0          # bottom-right texel
    write_exr(tmp_path / "s.exr", img)
    P = _P()
    P.image = tmp_path / "s.exr"
    # fov_y 90: tan_y = 1, tan_x = 2 (aspect 4:2). Texel centres at u = 1/8, v = 1/4 (top-left)
    # and u = 7/8, v = 3/4 (bottom-right): x / z = (2u - 1) tan_x, y / z = (1 - 2v) tan_y.
    z = 3.0
    tl = np.array([(2 / 8 - 1) * 2 * z, 0.5 * z, -z])
    br = np.array([(14 / 8 - 1) * 2 * z, -0.5 * z, -z])
    facing = np.array([[0.0, 0.0, 1.0]] * 2)                      # a wall facing the projector
    E = gl.unshadowed_irradiance(P, np.stack([tl, br]), facing)
    L = np.array(P.color) * P.intensity
    # E = pi L T n.(o - p) / z^3 = pi L T / z^2 on the facing wall (no cos^3 falloff there)
    np.testing.assert_allclose(E[0], np.pi * L * 1.0 / z ** 2, rtol=1e-5)
    np.testing.assert_allclose(E[1], np.pi * L * 3.0 / z ** 2, rtol=1e-5)
    # a tilted receiver off axis: radiant intensity pi L T / cos^3, E = I cos_r / d^2
    n = np.array([0.6, 0.0, 0.8])
    cos_t = z / np.linalg.norm(tl)
    want = np.pi * L / cos_t ** 3 * max(0.0, n @ (-tl) / np.linalg.norm(tl)) / (tl @ tl)
    np.testing.assert_allclose(gl.unshadowed_irradiance(P, tl[None], n[None])[0], want, rtol=1e-5)
    # behind the pinhole, outside the frustum, facing away: nothing
    out = gl.unshadowed_irradiance(P, np.array([[0, 0, 3.0], [3 * z, 0, -z], [0, 0, -z]]),
                                   np.array([[0, 0, -1.0], [0, 0, 1.0], [0, 0, -1.0]]))
    assert np.all(out == 0)


# ----------------------------------------------------------------------------- Mitsuba 3

def test_projector_matches_mitsuba(packet_dir, mitsuba_errors):
    from lookdev.extras.mitsuba_bridge import ensure_variant, photo_to_mitsuba_dict, render_mitsuba

    pk = load_packet(packet_dir)
    assert pk.photo("projected").lights == () and len(pk.photo("projected").projectors) == 1
    ours = render(pk, "projected", _presets(), quality="final")
    bsdfs = {s: {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": a}}}
             for s, a in ALBEDO.items()}
    d = photo_to_mitsuba_dict(packet_dir, "projected", bsdfs=bsdfs, integrator={"type": "path", "max_depth": 2},
                              spp=128)
    assert d["projector_0"]["type"] == "projector"
    ref = render_mitsuba(d, spp=128, seed=1)
    mean_lit, mean_all, lit, covered = mitsuba_errors(ref, ours)
    print(f"projector (mitsuba {ensure_variant()}): mean dE2000 lit {mean_lit:.3f} all {mean_all:.3f} "
          f"({lit.sum()} lit / {covered.sum()} px)")
    # the frustum's edges and the ball's shadow leave a good share of the board unlit
    assert lit.sum() > 400 and (covered & ~lit).sum() > 200
    assert mean_lit < 1.0, mean_lit
    # all covered pixels, unlit ones too: the ball's shadow (without it: 1.4) and the frustum's edge
    assert mean_all < 1.0, mean_all


# ----------------------------------------------------------------------------- as extra lights

def test_absent_or_dark_projector_is_bit_identical(packet_dir):
    """A packet without [[photos.projectors]] lights with photo.lights alone, and a projector of
    intensity 0 adds exactly nothing: the renders are np.array_equal."""
    pk = load_packet(packet_dir)
    assert pk.photo("plain").projectors == ()
    cache = RenderCache()
    plain = render(pk, "plain", _presets(), quality="final", cache=cache).image   # final: the compile the Mitsuba test made
    dark = render(pk, "dark", _presets(), quality="final", cache=cache).image
    assert plain.max() > 0.05
    assert np.array_equal(plain, dark)


def test_scatter_and_gummi_take_the_projector_with_its_weights(packet_dir):
    """The projector's light reaches the scatter grid (e_soft: all light; e_scatter: times its
    ``scatter`` weight) and Gummi (gummi_e times its ``gummi`` weight), like a light's."""
    from lookdev.geometry.scene import build_scene
    from lookdev.shading import build_static

    pk = load_packet(packet_dir)
    scene = build_scene(pk)
    pre = _presets({"scatter": {"amount": 0.5, "distance": 3.0}, "gummi": {"amount": 0.5, "falloff": [0.2, 0.2, 0.2]}})
    # each photo's own lights (shared_layout pads them to the packet's most, with unlit lights)
    st1 = build_static(pk, scene, pk.photo("projected"), pre, "preview", scale=0.5, shared_layout=False)
    stw = build_static(pk, scene, pk.photo("weighted"), pre, "preview", scale=0.5, shared_layout=False)
    g1, gw = st1.groups[0], stw.groups[0]
    assert float(np.asarray(g1.e_soft).max()) > 0.1
    np.testing.assert_array_equal(np.asarray(gw.e_soft), np.asarray(g1.e_soft))
    np.testing.assert_allclose(np.asarray(gw.e_scatter), 0.5 * np.asarray(g1.e_scatter), rtol=1e-6, atol=0)
    assert st1.gummi_e.shape[1] == 1 and float(np.asarray(st1.gummi_e).max()) > 0.1
    np.testing.assert_allclose(np.asarray(stw.gummi_e), 0.25 * np.asarray(st1.gummi_e), rtol=1e-6, atol=0)
    np.testing.assert_array_equal(np.asarray(stw.gummi_t), np.asarray(st1.gummi_t))
    # the diffuse sum is the projector's shadowed irradiance (the ball shadows the board)
    e = np.asarray(st1.e_diffuse)
    assert e.max() > 0.1 and (e.sum(1) == 0).sum() > 50


# ----------------------------------------------------------------------------- the loader

def _packet_with(tmp_path, **proj):
    folder = tmp_path / "pk"
    (folder / "slides").mkdir(parents=True)
    write_exr(folder / "slides" / "checker.exr", slide(4, 8))
    ball = trimesh.creation.icosphere(1, radius=5.0)
    P = dict(PROJ, **proj)
    P = {k: v for k, v in P.items() if v is not None}
    return write_packet(folder, "bad", [SynthObject("ball", ball, "food")],
                        [SynthPhoto("p", CAM, [{"kind": "dome", "intensity": 0.1}], size=(8, 8),
                                    extras={"projectors": [P]})])


@pytest.mark.parametrize("change,key,words", [
    ({"image": "slides/missing.exr"}, "photos[0].projectors[0].image", "does not exist"),
    ({"image": "../outside.exr"}, "photos[0].projectors[0].image", "leaves the packet"),
    ({"image": None}, "photos[0].projectors[0].image", "missing"),
    ({"fov_y_deg": 0.0}, "photos[0].projectors[0].fov_y_deg", "(0, 180)"),
    ({"fov_y_deg": "wide"}, "photos[0].projectors[0].fov_y_deg", "must be a number"),
    ({"up": [0.0, 0.0, 0.0]}, "photos[0].projectors[0].up", "parallel"),
    ({"fov_y_deg": 180.0}, "photos[0].projectors[0].fov_y_deg", "(0, 180)"),
    ({"look_at": PROJ["position"]}, "photos[0].projectors[0].look_at", "equals its position"),
    ({"intensity": -1.0}, "photos[0].projectors[0].intensity", ">= 0"),
])
def test_bad_projector_names_file_and_key(tmp_path, change, key, words):
    folder = _packet_with(tmp_path, **change)
    (tmp_path / "outside.exr").write_bytes((folder / "slides" / "checker.exr").read_bytes())
    with pytest.raises(LookdevError) as e:
        load_packet(folder)
    assert e.value.key == key and words in e.value.message and e.value.file.endswith("packet.toml")


def test_cli_packet_check_lists_projectors_and_fails_in_one_line(tmp_path):
    from lookdev.cli import main

    folder = _packet_with(tmp_path)
    buf, err = io.StringIO(), io.StringIO()
    with redirect_stdout(buf):
        assert main(["packet", "check", str(folder)]) == 0
    row = [ln for ln in buf.getvalue().splitlines() if "slides/checker.exr" in ln]
    assert len(row) == 1 and [c.strip() for c in row[0].strip("│ ").split("│")] == \
        ["p", "slides/checker.exr", "8x4", "36", "5000", "1", "1"]
    bad = _packet_with(tmp_path / "b", fov_y_deg=200.0)
    with redirect_stderr(err):
        assert main(["packet", "check", str(bad)]) == 2
    lines = err.getvalue().strip().splitlines()
    assert len(lines) == 1 and "packet.toml: photos[0].projectors[0].fov_y_deg: must be in (0, 180)" in lines[0]


def test_unknown_projector_key_is_kept_with_a_warning(tmp_path):
    """The spec's rule for unknown keys holds inside [[photos.projectors]] too: a warning, no error."""
    from lookdev.io.errors import LookdevWarning

    folder = _packet_with(tmp_path, beam="narrow")
    with pytest.warns(LookdevWarning, match=r"photos\[0\]\.projectors\[0\]\.beam"):
        pk = load_packet(folder)
    assert pk.photos[0].projectors[0].extras == {"beam": "narrow"}


def test_a_projector_behind_the_food_makes_a_photo_backlit(tmp_path):
    """The fit's 'no fit photo is backlit' warning counts projectors like lights: a photo lit only
    by a projector behind the ball is backlit, the same projector in front is not."""
    from lookdev.fitting.fitter import backlit

    front = load_packet(_packet_with(tmp_path / "front")).photo("p")
    behind = load_packet(_packet_with(tmp_path / "behind", position=[0.0, 10.0, -60.0], look_at=[0.0, 0.0, 0.0])).photo("p")
    assert not backlit(front, np.zeros(3)) and backlit(behind, np.zeros(3))

"""Bounce light from open surfaces (issue #13, extension 3; lookdev.shading.bounce).

The reference is Mitsuba 3's path tracer at max_depth 3 (camera -> ball -> board -> light: the
direct light plus exactly one diffuse bounce) on a Lambertian ball on a bright Lambertian board,
lit by a rect from the side so the ball's underside sees a strongly lit board. Mitsuba's third
bounce also lights the board with the ball's light, which lookdev does not model (one bounce,
board -> food), so the comparison is over the BALL's fully covered pixels only.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from jax.test_util import check_grads

from lookdev import shading
from lookdev.extras.synth import SynthObject, SynthPhoto, write_packet
from lookdev.geometry.scene import build_scene
from lookdev.io.errors import LookdevError
from lookdev.io.packet import load_packet
from lookdev.io.preset import preset_from_dict
from lookdev.tools.metrics import delta_e2000
from lookdev.tools.rendering import RenderCache, render

H = W = 48
LIGHT = {"kind": "rect", "position": [45.0, 30.0, 25.0], "look_at": [10.0, -10.0, 0.0], "up": [0.0, 1.0, 0.0],
         "size": [25.0, 25.0], "color": [1.0, 1.0, 1.0], "intensity": 30.0}
CAM = {"position": [-10.0, 6.0, 60.0], "look_at": [0.0, -2.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0}
ALBEDO = {"food": [0.6, 0.6, 0.6], "board": [0.8, 0.8, 0.8]}


def _preset(slot, bounce=None):
    d = {"format": "lookdev-material/1", "name": slot, "diffuse": {"color": ALBEDO[slot]}}
    if bounce is not None:
        d["bounce"] = {"amount": bounce}
    return preset_from_dict(d)


@pytest.fixture(scope="module")
def packet_dir(tmp_path_factory):
    folder = tmp_path_factory.mktemp("bounce-ball")
    ball = trimesh.creation.icosphere(4, radius=10.0)
    board = trimesh.Trimesh(vertices=[[-60, -10, -60], [60, -10, -60], [60, -10, 60], [-60, -10, 60]],
                            faces=[[0, 2, 1], [0, 3, 2]], process=False)
    photos = [SynthPhoto("side", CAM, [LIGHT], size=(H, W)),
              SynthPhoto("side_off", CAM, [LIGHT], size=(H, W), extras={"bounce": False})]
    return write_packet(folder, "bounce-ball", [SynthObject("ball", ball, "food"), SynthObject("board", board, "board")],
                        photos)


@pytest.fixture(scope="module")
def cache():
    return RenderCache()


@pytest.fixture(scope="module")
def renders(packet_dir, cache):
    """(packet, image with bounce, image without, static with bounce, presets with bounce)."""
    pk = load_packet(packet_dir)
    with_b = {"food": _preset("food", 1.0), "board": _preset("board")}
    on = render(pk, "side", with_b, quality="final", cache=cache)
    off = render(pk, "side", {"food": _preset("food"), "board": _preset("board")}, quality="final", cache=cache)
    st = shading.build_static(pk, cache.scene(pk), pk.photo("side"), with_b, "final")   # bounce from scene.cache
    return pk, on.image, off.image, st, with_b


def _ball_pixels(pk):
    scene = build_scene(pk)
    g = shading.gbuffer(scene, pk.photo("side").camera, H, W, 3)
    cnt = np.bincount(g["pix"][g["obj"] == 0], minlength=H * W).reshape(H, W)
    return cnt == 9


def test_bounce_matches_mitsuba_max_depth_3(packet_dir, renders):
    from lookdev.extras.mitsuba_bridge import ensure_variant, photo_to_mitsuba_dict, render_mitsuba

    pk, on, off, _, _ = renders
    bsdfs = {s: {"type": "twosided", "bsdf": {"type": "diffuse", "reflectance": {"type": "rgb", "value": a}}}
             for s, a in ALBEDO.items()}
    d = photo_to_mitsuba_dict(packet_dir, "side", bsdfs=bsdfs, integrator={"type": "path", "max_depth": 3}, spp=512)
    ref = render_mitsuba(d, spp=512, seed=1)
    ball = _ball_pixels(pk)
    with_bounce = float(delta_e2000(ref, on)[ball].mean())
    without = float(delta_e2000(ref, off)[ball].mean())
    print(f"mitsuba {ensure_variant()} max_depth 3, ball ({ball.sum()} px): mean dE2000 with bounce "
          f"{with_bounce:.3f}, without {without:.3f}")
    assert ball.sum() > 500
    assert with_bounce < 1.0, with_bounce
    assert without > 3.0, without      # the bounce matters in this scene: without it the test fails


def test_absent_section_is_off_and_bit_identical(packet_dir, renders, cache):
    pk, _, off, _, _ = renders
    presets = {"food": _preset("food"), "board": _preset("board")}
    assert shading.used_terms(presets) == frozenset()
    scene = cache.scene(pk)
    lean = shading.build_static(pk, scene, pk.photo("side"), presets, "final")
    assert lean.bounce_e is None and all(g.bounce_e is None for g in lean.groups)
    # the bounce data built, amount 0: exactly the image of the program without it
    full = shading.build_static(pk, scene, pk.photo("side"), presets, "final", terms={"bounce"})
    assert full.bounce_e is not None and float(jnp.max(full.bounce_e)) > 0
    img = np.asarray(shading.shade_jit(shading.preset_params(presets, full, pk.units), full))
    assert np.array_equal(img, off)
    assert np.array_equal(np.asarray(shading.shade_jit(shading.preset_params(presets, lean, pk.units), lean)), off)


def test_photo_key_switches_it_off(renders, cache):
    pk, on, off, _, presets = renders
    img = render(pk, "side_off", presets, quality="final", cache=cache).image
    assert np.array_equal(img, off)
    assert not np.array_equal(on, off)


def test_bounce_is_linear_and_differentiable_in_board_albedo(renders):
    pk, on, off, st, presets = renders
    params = shading.preset_params(presets, st, pk.units)
    b = st.slot_names.index("board")
    food = np.asarray(st.obj) == 0

    @jax.jit
    def food_light(color):
        p = dict(params, **{"diffuse.color": params["diffuse.color"].at[b].set(color)})
        return jnp.sum(shading.shade_points(p, st)[food])

    c0 = jnp.asarray(ALBEDO["board"], jnp.float32)
    check_grads(food_light, (c0,), order=1, modes=("rev",), eps=1e-2, atol=2e-2, rtol=2e-2)
    assert np.all(np.asarray(jax.grad(food_light)(c0)) > 0)
    # linear in the board's colour, and a black board adds nothing: the food's no-bounce light
    with_b, half, dark = (float(food_light(c)) for c in (c0, 0.5 * c0, jnp.zeros(3)))
    assert with_b - dark > 0.2 * dark
    assert abs((with_b - dark) - 2.0 * (half - dark)) < 1e-3 * (with_b - dark)
    p0 = dict(params, **{"bounce.amount": jnp.zeros_like(params["bounce.amount"])})
    assert abs(dark - float(jnp.sum(shading.shade_points(p0, st)[food]))) < 1e-4 * dark


def test_bad_bounce_key_names_file_and_key(packet_dir, tmp_path):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(packet_dir, bad)
    text = (bad / "packet.toml").read_text()
    (bad / "packet.toml").write_text('bounce = "yes"\n' + text)
    with pytest.raises(LookdevError) as e:
        load_packet(bad)
    assert "packet.toml" in str(e.value) and "bounce" in str(e.value)

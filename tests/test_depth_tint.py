"""View-depth tint and edge transmission (``[depth_tint]``; issue #13, extension 2; shading/depth.py).

Independent truths: a slab of known thickness seen through a pinhole (the view path is exactly
thickness / |cos| of the ray against the slab normal), Beer-Lambert at the key's own distance
(T = color exactly), finite differences (check_grads) through the renderer's shade_points, and
Mitsuba 3's volumetric path tracer on a purely absorbing, index-matched ball in front of a
coloured dome, where the radiance through the ball is dome * exp(-sigma_t t) and lookdev's
term, set from sigma_t, must match it.
"""
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from jax.test_util import check_grads

from lookdev import shading
from lookdev.extras.synth import SynthObject, SynthPhoto, write_packet
from lookdev.fitting.unknowns import select_params
from lookdev.io.errors import LookdevError
from lookdev.io.packet import load_packet
from lookdev.io.preset import SPECS, preset_from_dict
from lookdev.shading import depth
from lookdev.shading.static import DEPTH
from lookdev.tools.rendering import RenderCache, render

TINY = shading.RenderSettings(ss=1, grid=20, surface_samples=1500, gummi_res=64, gummi_layers=4,
                              lights=shading.Quality.draft())
CAM = {"position": [18.0, 12.0, 60.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0}
DOME = [0.2, 0.5, 1.0]
LIGHTS = [{"kind": "rect", "position": [30.0, 30.0, 40.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
           "size": [40.0, 40.0], "color": [1.0, 1.0, 1.0], "intensity": 2.0},
          {"kind": "dome", "color": DOME, "intensity": 0.5}]
THICK = 4.0
TINT = {"amount": 0.8, "distance": 2.0, "color": [0.6, 0.4, 0.2]}


def _preset(tint=None, **extra):
    d = {"format": "lookdev-material/1", "name": "food", "diffuse": {"color": [0.6, 0.5, 0.4]}, **extra}
    if tint is not None:
        d["depth_tint"] = tint
    return preset_from_dict(d)


@pytest.fixture(scope="module")
def slab(tmp_path_factory):
    """A 20 x 20 x THICK mm slab seen face on; a second photo with a board behind it."""
    tmp = tmp_path_factory.mktemp("depth")
    box = trimesh.creation.box(extents=(20.0, 20.0, THICK))
    board = trimesh.Trimesh(vertices=[[-30, -30, -8], [30, -30, -8], [30, 30, -8], [-30, 30, -8]],
                            faces=[[0, 1, 2], [0, 2, 3]], process=False)
    pk = load_packet(write_packet(tmp / "slab", "slab", [SynthObject("slab", box, "food")],
                                  [SynthPhoto("p", CAM, LIGHTS, size=(32, 32))]))
    pkb = load_packet(write_packet(tmp / "slab-board", "slab-board",
                                   [SynthObject("slab", box, "food"), SynthObject("board", board, "board")],
                                   [SynthPhoto("p", CAM, LIGHTS, size=(32, 32))]))
    cache = RenderCache()
    preset = _preset(TINT)
    st = shading.build_static(pk, cache.scene(pk), pk.photos[0], {"food": preset}, TINY)
    return pk, pkb, cache, preset, st


def _front_through(st):
    """Points on the slab's front face whose ray leaves through its back face (not a side)."""
    pos, ray = np.asarray(st.pos, np.float64), -np.asarray(st.view, np.float64)
    front = np.abs(pos[:, 2] - THICK / 2) < 1e-3
    ex = pos + ray * (THICK / np.abs(ray[:, 2]))[:, None]
    return front & (np.abs(ex[:, 0]) < 9.9) & (np.abs(ex[:, 1]) < 9.9), THICK / np.abs(ray[:, 2])


def test_slab_view_path_is_thickness_over_cos(slab):
    pk, _, _, _, st = slab
    assert DEPTH in st.terms and st.depth is not None
    sel, want = _front_through(st)
    t, w, op = (np.asarray(x) for x in (st.depth.t, st.depth.w, st.depth.open))
    assert sel.sum() > 250 and (~sel).sum() > 20
    assert np.all(w == 1) and np.all(op == 1)          # every ray leaves the slab and sees the dome
    np.testing.assert_allclose(t[sel], want[sel], rtol=0, atol=2e-4)
    # the obliquity matters here (the 1/cos is up to 1.8 % at the corners), so a camera-axis depth fails
    assert (want[sel].max() - THICK) > 20 * 2e-4
    assert np.all(t[~sel] < want[~sel] + 2e-4)          # side walls and edge rays leave sooner
    np.testing.assert_array_equal(np.asarray(st.depth.behind), np.float32(0.5) * np.asarray(DOME, np.float32))


def test_beer_lambert_at_the_keys_distance():
    d = jnp.full(3, 2.0)
    col = jnp.asarray([[0.6, 0.4, 0.2]] * 3, jnp.float32)
    T = np.asarray(depth.transmittance(jnp.asarray([0.0, 2.0, 4.0]), d, col))
    np.testing.assert_allclose(T[0], 1.0, rtol=1e-6)
    np.testing.assert_allclose(T[1], [0.6, 0.4, 0.2], rtol=1e-6)              # T = color at t = distance
    np.testing.assert_allclose(T[2], np.square([0.6, 0.4, 0.2]), rtol=1e-5)   # and color^2 at twice it
    # the mix: black food, full amount, open behind -> exactly T * behind; occluded -> the food unchanged
    dd = depth.DepthData(t=jnp.asarray([2.0, 2.0]), w=jnp.ones(2), open=jnp.asarray([1.0, 0.0]),
                         behind=jnp.asarray([1.0, 2.0, 4.0]))
    body = jnp.asarray([[0.0, 0.0, 0.0], [0.3, 0.2, 0.1]])
    out = np.asarray(depth.depth_tint(body, jnp.ones(2), jnp.full(2, 2.0), col[:2], dd))
    np.testing.assert_allclose(out[0], [0.6, 0.8, 0.8], rtol=1e-6)
    np.testing.assert_allclose(out[1], [0.3, 0.2, 0.1], rtol=1e-6)


def test_board_behind_leaves_the_food_alone(slab):
    _, pkb, cache, preset, _ = slab
    presets = {"food": preset, "board": preset_from_dict({"format": "lookdev-material/1", "name": "board",
                                                          "diffuse": {"color": [0.5, 0.5, 0.5]}})}
    st = shading.build_static(pkb, cache.scene(pkb), pkb.photos[0], presets, TINY)
    food = np.asarray(st.obj) == 0
    sel, want = _front_through(st)
    sel &= food
    np.testing.assert_allclose(np.asarray(st.depth.t)[sel], want[sel], atol=2e-4)
    assert np.all(np.asarray(st.depth.open)[food] == 0)           # the board lies behind every food ray
    assert np.all(np.asarray(st.depth.w)[~food] == 0)             # the open board has no inside
    params = shading.preset_params(presets, st, pkb.units)
    t = jax.jit(shading.shade_terms)(params, st)
    np.testing.assert_array_equal(np.asarray(t["depth"])[sel], np.asarray(t["crumb"] + t["gummi"])[sel])
    # the term is one direct call of depth.depth_tint (no second copy), and the coat consumes it
    gp = {k: params[k][st.slot] for k in ("depth_tint.amount", "depth_tint.distance", "depth_tint.color")}
    direct = depth.depth_tint(t["crumb"], gp["depth_tint.amount"], gp["depth_tint.distance"],
                              gp["depth_tint.color"], st.depth) + t["gummi"]
    np.testing.assert_allclose(np.asarray(t["depth"]), np.asarray(direct), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(np.asarray(t["coated"]), np.asarray(t["depth"]), rtol=1e-6, atol=1e-7)  # no coat



def test_absent_section_is_off_and_bit_identical(slab):
    pk, _, cache, preset, st_on = slab
    plain = {"food": _preset()}
    assert DEPTH not in shading.used_terms(plain)
    scene = cache.scene(pk)
    lean = shading.build_static(pk, scene, pk.photos[0], plain, TINY)
    assert lean.depth is None and DEPTH not in lean.terms
    img = np.asarray(shading.shade_jit(shading.preset_params(plain, lean, pk.units), lean))
    # the term's static built, amount 0 (the section absent): exactly the image without it
    full = shading.build_static(pk, scene, pk.photos[0], plain, TINY, terms=shading.used_terms(plain) | {DEPTH})
    assert full.depth is not None
    same = np.asarray(shading.shade_jit(shading.preset_params(plain, full, pk.units), full))
    assert np.array_equal(img, same)
    on = np.asarray(shading.shade_jit(shading.preset_params({"food": preset}, st_on, pk.units), st_on))
    assert np.abs(on - img).max() > 1e-2        # and switched on, it changes the picture
    assert DEPTH in shading.terms_of_keys(select_params("depth_tint"))


def test_gradients_in_every_key(slab):
    pk, _, _, preset, st = slab
    params = shading.preset_params({"food": preset}, st, pk.units)

    def total(amount, distance, color):
        p = dict(params, **{"depth_tint.amount": amount[None], "depth_tint.distance": distance[None],
                            "depth_tint.color": color[None]})
        return jnp.sum(shading.shade_points(p, st)) / st.pos.shape[0]

    f = jax.jit(total)
    args = (jnp.float32(0.8), jnp.float32(2.0), jnp.asarray([0.6, 0.4, 0.2], jnp.float32))
    check_grads(f, args, order=1, modes=("fwd", "rev"), eps=1e-2, atol=2e-2, rtol=2e-2)
    g = jax.grad(f, argnums=(0, 1, 2))(*args)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in g)
    assert abs(float(g[0])) > 1e-3 and abs(float(g[1])) > 1e-4 and np.all(np.abs(np.asarray(g[2])) > 1e-4)
    # NaN-safe at the edges of the ranges: amount 0, color 0 and 1, a tiny distance
    edge = (jnp.float32(0.0), jnp.float32(1e-6), jnp.asarray([0.0, 1.0, 0.5], jnp.float32))
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.grad(f, argnums=(0, 1, 2))(*edge))


def test_keys_fittable_bounded_and_checked(tmp_path):
    # distance and color reach a pixel only as -ln(color) / distance: the fit keeps distance
    assert select_params("depth_tint") == ("depth_tint.amount", "depth_tint.color")
    with pytest.raises(LookdevError):
        select_params("depth_tint.distance")
    assert (SPECS["depth_tint.amount"].lo, SPECS["depth_tint.amount"].hi) == (0.0, 1.0)
    assert SPECS["depth_tint.distance"].length == 1 and SPECS["depth_tint.color"].hi == 1.0
    with pytest.raises(LookdevError) as e:
        _preset({"amount": 1.5})
    assert "depth_tint.amount" in str(e.value)
    # lengths convert on bind: 0.2 cm is 2 mm
    p = preset_from_dict({"format": "lookdev-material/1", "name": "f", "units": "cm", "depth_tint": {"distance": 0.2}})
    assert abs(p.converted("mm").values["depth_tint.distance"] - 2.0) < 1e-9


def test_absorbing_ball_matches_mitsuba(tmp_path, mitsuba_errors):
    """An index-matched (null BSDF), purely absorbing ball in front of a coloured dome: Mitsuba's
    volpathmis gives dome * exp(-sigma_t t); lookdev's food is black and [depth_tint] amount 1,
    distance 1 mm, color exp(-sigma_t * 1 mm) is the same law through the view depth."""
    from lookdev.extras.mitsuba_bridge import ensure_variant, photo_to_mitsuba_dict, render_mitsuba

    H = W = 40
    sigma_t = np.array([0.04, 0.12, 0.3])          # per mm: red passes furthest
    dome = {"kind": "dome", "color": [0.9, 0.8, 0.6], "intensity": 1.0}
    cam = {"position": [8.0, 6.0, 50.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 20.0}
    ball = trimesh.creation.icosphere(3, radius=6.0)
    pdir = write_packet(tmp_path / "ball", "ball", [SynthObject("ball", ball, "food")],
                        [SynthPhoto("p", cam, [dome], size=(H, W))])
    pk = load_packet(pdir)
    black = {"format": "lookdev-material/1", "name": "food", "diffuse": {"color": [0.0, 0.0, 0.0]}}
    tinted = preset_from_dict(dict(black, depth_tint={"amount": 1.0, "distance": 1.0,
                                                      "color": [float(x) for x in np.exp(-sigma_t)]}))
    cache = RenderCache()
    on = render(pk, "p", {"food": tinted}, quality="draft", cache=cache)
    off = render(pk, "p", {"food": preset_from_dict(black)}, quality="draft", cache=cache)
    medium = {"type": "homogeneous", "albedo": {"type": "rgb", "value": [0.0, 0.0, 0.0]},
              "sigma_t": {"type": "rgb", "value": [float(x) for x in sigma_t]}}
    d = photo_to_mitsuba_dict(pdir, "p", bsdfs={"food": {"type": "null"}}, interiors={"food": medium},
                              integrator={"type": "volpathmis", "max_depth": 8}, spp=4096)
    ref = render_mitsuba(d, spp=4096, seed=3)    # ~1 s: absorption-only paths are cheap, and noisy
    lit_on, cov_on, lit, covered = mitsuba_errors(ref, on)
    _, cov_off, _, _ = mitsuba_errors(ref, off)
    print(f"mitsuba {ensure_variant()} absorbing ball ({covered.sum()} px): mean dE2000 with depth_tint "
          f"{cov_on:.3f} (lit {lit_on:.3f}), without {cov_off:.3f}")
    assert covered.sum() > 300
    assert cov_on < 0.6, cov_on
    assert cov_off > 20.0, cov_off       # black food without the term: the see-through is everything here


def test_gallery_draws_it_beside_the_one_lobe_look():
    from lookdev.tools.gallery import gallery_entries, one_lobe

    p = _preset(TINT)
    entries = gallery_entries([p])
    assert [lb for _, lb in entries] == ["food", "food 1 lobe"]
    assert "depth_tint" not in one_lobe(p).sections and DEPTH not in shading.used_terms({"f": one_lobe(p)})


def test_gummi_is_not_thinned_again(slab):
    """Gummi is light that already came through the food from a light: added after the term."""
    pk, _, cache, _, _ = slab
    presets = {"food": _preset(TINT, gummi={"amount": 2.0, "falloff": [0.1, 0.2, 0.4]})}
    st = shading.build_static(pk, cache.scene(pk), pk.photos[0], presets, TINY)
    params = shading.preset_params(presets, st, pk.units)
    t = jax.jit(shading.shade_terms)(params, st)
    gp = [params[k][st.slot] for k in ("depth_tint.amount", "depth_tint.distance", "depth_tint.color")]
    assert float(jnp.max(t["gummi"])) > 1e-3
    np.testing.assert_allclose(np.asarray(t["depth"]), np.asarray(depth.depth_tint(t["crumb"], *gp, st.depth) + t["gummi"]),
                               rtol=1e-6, atol=1e-7)
    thinned = np.asarray(depth.depth_tint(t["crumb"] + t["gummi"], *gp, st.depth))
    assert np.abs(thinned - np.asarray(t["depth"])).max() > 1e-4

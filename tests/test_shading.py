"""The assembled food model (shading.py) on small scenes: behaviour the seed describes,
every core preset key changes the picture, and gradients agree with finite differences."""
import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import trimesh
from jax.test_util import check_grads

from lookdev import shading
from lookdev.io.packet import load_packet
from lookdev.io.preset import PARAMS, default_preset, preset_from_dict, with_values
from lookdev.tools.rendering import RenderCache
from lookdev.extras.synth import SynthObject, SynthPhoto, write_packet

TINY = shading.RenderSettings(ss=1, grid=20, surface_samples=1500, gummi_res=64, gummi_layers=4,
                              lights=shading.Quality.draft())
CAM = {"position": [0.0, 0.0, 60.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0}
KEY = {"kind": "rect", "position": [30.0, 30.0, 40.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
       "size": [40.0, 40.0], "color": [1.0, 1.0, 1.0], "intensity": 2.0}
BACK = {"kind": "distant", "direction": [0.0, 0.0, 1.0], "color": [1.0, 1.0, 1.0], "intensity": 3.0}


def _packet(tmp_path, name, objects, lights, size=24, **kw):
    return load_packet(write_packet(tmp_path / name, name, objects, [SynthPhoto("p", CAM, lights, size=(size, size))], **kw))


def _static(pk, presets, settings=TINY):
    cache = RenderCache()
    return shading.build_static(pk, cache.scene(pk), pk.photos[0], presets, settings)


@pytest.fixture(scope="module")
def grape(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("grape")
    return _packet(tmp, "grape", [SynthObject("g", trimesh.creation.icosphere(3, radius=10.0), "food")],
                   [KEY, BACK, {"kind": "dome", "color": [1.0, 1.0, 1.0], "intensity": 0.05}], size=40)


@pytest.fixture(scope="module")
def grape_static(grape):
    return _static(grape, {"food": default_preset("g")})


def _img(params, st):
    return np.asarray(shading.shade_jit(params, st))


def test_every_core_key_changes_the_render(grape, grape_static):
    st = grape_static
    base_preset = default_preset("g")
    base = _img(shading.preset_params({"food": base_preset}, st, "mm"), st)
    assert np.all(np.isfinite(base)) and base.max() > 0
    for spec in PARAMS:
        if not spec.core:
            continue
        v = base_preset.values[spec.key]
        if spec.size == 3:
            new = tuple(min(spec.hi, x * 0.5 + (0.3 if spec.hi > 1 else 0.1)) for x in v)
        else:
            new = v * 0.5 if v > 0 else 0.5
            if spec.length == 1:  # lengths below a voxel are resolved by the trilinear stencil only
                new = v * 6.0
            new = min(new, spec.hi)
        p = with_values(base_preset, {spec.key: new})
        img = _img(shading.preset_params({"food": p}, st, "mm"), st)
        assert np.abs(img - base).max() > 1e-4, f"{spec.key} does not change the render"


def test_backlit_sphere_glows_more_on_camera_side_as_distance_grows(tmp_path):
    pk = _packet(tmp_path, "backlit", [SynthObject("g", trimesh.creation.icosphere(3, radius=10.0), "food")], [BACK])
    scatter_only = preset_from_dict({"format": "lookdev-material/1", "name": "s", "diffuse": {"color": [0.5, 0.5, 0.5]},
                                     "scatter": {"distance": 1.0, "amount": 1.0, "blend": 0.1}})
    st = _static(pk, {"food": scatter_only}, dataclasses.replace(TINY, grid=24))
    means = []
    for d in (1.0, 3.0, 6.0):
        img = _img(shading.preset_params({"food": with_values(scatter_only, {"scatter.distance": d})}, st, "mm"), st)
        means.append(float(img[img.sum(-1) > 0].mean()) if (img.sum(-1) > 0).any() else 0.0)
    assert means[0] < means[1] < means[2], means


def test_two_materials_do_not_bleed_unless_grouped(tmp_path):
    left = trimesh.creation.box((4, 10, 10))
    left.apply_translation([-2.5, 0, 0])
    right = trimesh.creation.box((10, 10, 10))
    right.apply_translation([5.5, 0, 0])
    # light only the red one (left) from the left, so any scatter on the right is bleed
    light = [{"kind": "distant", "direction": [1.0, 0.0, 0.0], "color": [1.0, 1.0, 1.0], "intensity": 3.0}]
    objs = [SynthObject("steak", left, "steak"), SynthObject("potato", right, "potato")]
    mk = lambda n: preset_from_dict({"format": "lookdev-material/1", "name": n, "diffuse": {"color": [0.0, 0.0, 0.0]},  # noqa: E731
                                     "scatter": {"distance": 4.0, "amount": 1.0, "blend": 0.0}})
    presets = {"steak": mk("steak"), "potato": mk("potato")}
    res = {}
    for grouped in (False, True):
        pk = _packet(tmp_path, f"pair-{str(grouped).lower()}", objs, light, size=32,
                     extras={"scatter_groups": [["steak", "potato"]]} if grouped else None)
        st = _static(pk, presets)
        pts = np.asarray(st.pos)
        rgb = np.asarray(shading.shade_points(shading.preset_params(presets, st, "mm"), st))
        potato_front = (np.asarray(st.slot) == 1) & (np.abs(pts[:, 2] - 5) < 0.1) & (pts[:, 0] < 3.0)
        res[grouped] = float(rgb[potato_front].mean())
    # the potato sees no light of its own (the steak shadows it): what it shows is bleed
    assert res[True] > 0.02
    assert res[False] < 0.05 * res[True], res


def test_gradients_match_finite_differences(tmp_path):
    pk = _packet(tmp_path, "grad", [SynthObject("g", trimesh.creation.icosphere(2, radius=10.0), "food")],
                 [KEY, BACK, {"kind": "dome", "color": [1.0, 1.0, 1.0], "intensity": 0.05}], size=12)
    preset = default_preset("g")
    st = _static(pk, {"food": preset})
    p0 = shading.preset_params({"food": preset}, st, "mm")
    core = [s.key for s in PARAMS if s.core]
    w = jnp.asarray(np.random.default_rng(0).random((12, 12, 3)), jnp.float32)

    def f(*vals):
        p = dict(p0)
        for k, v in zip(core, vals):
            p[k] = v
        return jnp.sum(shading.shade(p, st) * w)

    vals = tuple(p0[k].astype(jnp.float32) for k in core)
    jax.config.update("jax_enable_x64", False)
    check_grads(f, vals, order=1, modes=["rev"], eps=2e-3, atol=0.05, rtol=0.05)

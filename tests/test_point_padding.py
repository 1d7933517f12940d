"""Shaded points padded to a size bucket (shading.static.pad_points) and the fit photos of one
structure shaded by one vmap (fitting.residual._renders): the pictures do not change, and a
packet's photos share one traced shade program.

Why it matters (issue #14): potato-sphere's four draft photos had four shade programs and the
fit's step program held one copy of the shade graph per fit photo; padded, three of the four
share one program and the step holds one copy for its two fit photos.
"""
from __future__ import annotations

from pathlib import Path

import jax
import numpy as np
import pytest
import trimesh

from lookdev import shading
from lookdev.extras import synth
from lookdev.fitting import residual as R
from lookdev.geometry import raster
from lookdev.io import preset as P
from lookdev.io.packet import load_packet
from lookdev.geometry.scene import build_scene
from lookdev.shading.background import composite

KEY = [{"kind": "rect", "position": [-40.0, 40.0, 50.0], "look_at": [0.0, 0.0, 0.0], "size": [30.0, 30.0],
        "color": [1.0, 1.0, 1.0], "intensity": 4.0},
       {"kind": "dome", "color": [1.0, 1.0, 1.0], "intensity": 0.1}]


def _cam(x, z=60.0):
    return {"position": [x, 0.0, z], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0}


# a library preset with every core term (scatter, Gummi, cards, specular) and a texture
PRESET = P.load_preset(Path(__file__).resolve().parent.parent / "materials" / "potato-raw.toml")


@pytest.fixture(scope="module")
def statics(tmp_path_factory):
    """Two photos of a ball from slightly different places (their real point counts differ, 1992
    and ~1960, in one size bucket), and one much closer (another bucket)."""
    folder = tmp_path_factory.mktemp("pad")
    ball = trimesh.creation.icosphere(subdivisions=3, radius=10.0)
    photos = [synth.SynthPhoto("a", _cam(0.0), KEY, size=(40, 40)),
              synth.SynthPhoto("b", _cam(3.0, 60.5), KEY, size=(40, 40)),
              synth.SynthPhoto("near", {**_cam(0.0), "position": [0.0, 0.0, 35.0]}, KEY, size=(40, 40))]
    synth.write_packet(folder, "pad", [synth.SynthObject("ball", ball, "food")], photos)
    pk = load_packet(folder)
    scene = build_scene(pk)
    presets = {"food": PRESET}
    return {ph.name: shading.build_static(pk, scene, pk.photo(ph.name), presets, "draft") for ph in photos}, pk


def test_padding_rows_are_outside_the_image_and_change_no_pixel(statics):
    sts, pk = statics
    for name, st in sts.items():
        n, H, W = shading.real_points(st), st.height, st.width
        pix = np.asarray(st.pix)
        assert st.pix.shape[0] == raster._bucket(n + 1) > n, name
        assert np.all(pix[:n] < H * W) and np.all(pix[n:] == H * W), name   # padding maps to no pixel
        # the real points are every covered supersample (draft is not adaptive)
        assert n == int(round(shading.coverage(st).sum() * st.ss * st.ss)), name
        cut = shading.unpadded(st)
        assert cut.pos.shape[0] == n and cut.groups[0].pix.shape[0] == int(np.sum(np.asarray(st.groups[0].pix) < n))
        params = shading.preset_params({"food": PRESET}, st, pk.units)
        img, ref = np.asarray(shading.shade(params, st)), np.asarray(shading.shade(params, cut))
        assert np.all(np.isfinite(img))
        np.testing.assert_allclose(img, ref, rtol=2e-6, atol=1e-7)


def test_photos_in_one_bucket_share_one_shade_program(statics):
    sts, pk = statics
    a, b, near = sts["a"], sts["b"], sts["near"]
    assert shading.real_points(a) != shading.real_points(b)
    assert a.pix.shape == b.pix.shape and near.pix.shape != a.pix.shape
    params = shading.preset_params({"food": PRESET}, a, pk.units)
    shade = jax.jit(shading.shade)   # a fresh program cache for this test
    for st in (a, b):
        jax.block_until_ready(shade(params, st))
    assert shade._cache_size() == 1   # b reuses a's trace and compile
    jax.block_until_ready(shade(params, near))
    assert shade._cache_size() == 2


def test_the_fit_renders_photos_of_one_structure_in_one_vmap(statics):
    sts, pk = statics
    a, b, near = sts["a"], sts["b"], sts["near"]
    params = shading.preset_params({"food": PRESET}, a, pk.units)
    assert R._structure(a) == R._structure(b) != R._structure(near)
    out = R._renders(params, [a, near, b])
    for st, img in zip((a, near, b), out):
        ref = composite(shading.shade(params, st), st.behind)
        np.testing.assert_allclose(np.asarray(img), np.asarray(ref), rtol=2e-6, atol=1e-7)
    # one image assembly (segment_sum's scatter-add) for a and b together, one for near
    jaxpr = jax.make_jaxpr(lambda p: R._renders(p, [a, near, b]))(params).jaxpr
    adds = [e for e in jaxpr.eqns if e.primitive.name == "scatter-add" and e.outvars[0].aval.shape[-1] == 3
            and e.outvars[0].aval.shape[-2] == a.height * a.width]
    assert sorted(e.outvars[0].aval.shape[0] if e.outvars[0].aval.ndim == 3 else 1 for e in adds) == [1, 2]

"""Numerical robustness: gradients stay finite at the edges of the model; an absurd fit start
either converges or says it did not, and keeps the best parameters it saw."""
from __future__ import annotations

import json
import math
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .conftest import _preset_dict, edit_packet, run_cli, write_toml

CORE = ("diffuse.color", "diffuse.softening", "diffuse.softening_distance", "scatter.distance", "scatter.pre_tint",
        "scatter.post_tint", "scatter.amount", "scatter.blend", "gummi.falloff", "gummi.amount",
        "reflection.strength", "reflection.softness", "reflection.ior", "specular.strength", "specular.roughness")


def _static(folder, preset_file, photo="key"):
    from lookdev import shading
    from lookdev.io.packet import load_packet
    from lookdev.io.preset import load_preset
    from lookdev.geometry.scene import build_scene

    pk = load_packet(folder)
    presets = {"food": load_preset(preset_file)}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        st = shading.build_static(pk, build_scene(pk), pk.photo(photo), presets, "draft", 1.0,
                                  max_distance={"food": 4.0})
    return st, shading.preset_params(presets, st, pk.units)


@eqx.filter_jit
def _grads(params, st):
    from lookdev.shading import shade

    def f(core):
        return jnp.sum(shade({**params, **core}, st))
    core = {k: params[k] for k in CORE}
    return f(core), jax.grad(f)(core)


def _assert_finite(value, grads, what):
    assert np.isfinite(float(value)), what
    for k, g in grads.items():
        assert np.all(np.isfinite(np.asarray(g))), f"{what}: d/d {k} = {np.asarray(g)}"


def _with(params, **vals):
    out = dict(params)
    for k, v in vals.items():
        k = k.replace("__", ".")
        out[k] = jnp.full_like(out[k], v)
    return out


def test_gradients_finite_at_the_edges(packet, base):
    st, p = _static(packet, base["preset"])
    _assert_finite(*_grads(p, st), "base")
    _assert_finite(*_grads(_with(p, scatter__distance=0.0, diffuse__softening_distance=0.0), st), "zero scatter distance")
    _assert_finite(*_grads(_with(p, scatter__blend=0.0, reflection__softness=0.0, specular__roughness=1e-6,
                                 reflection__ior=1.0), st), "hard blend, sharp cards, ior 1")
    _assert_finite(*_grads(_with(p, diffuse__color=0.0, scatter__amount=0.0, gummi__falloff=0.0,
                                 scatter__pre_tint=0.0), st), "all zero")
    _assert_finite(*_grads(_with(p, gummi__falloff=1e6, scatter__distance=1e6), st), "huge falloff and distance")
    # zero thickness everywhere, and no light at all (zero irradiance)
    st0 = eqx.tree_at(lambda s: s.gummi_t, st, jnp.zeros_like(st.gummi_t))
    _assert_finite(*_grads(p, st0), "zero thickness")
    dark = eqx.tree_at(lambda s: (s.e_diffuse, s.gummi_e, s.spec_e), st,
                       (jnp.zeros_like(st.e_diffuse), jnp.zeros_like(st.gummi_e), jnp.zeros_like(st.spec_e)))
    dark = eqx.tree_at(lambda s: [g.e_scatter for g in s.groups] + [g.e_soft for g in s.groups], dark,
                       [jnp.zeros_like(g.e_scatter) for g in st.groups] + [jnp.zeros_like(g.e_soft) for g in st.groups])
    v, g = _grads(_with(p, scatter__distance=0.0), dark)
    _assert_finite(v, g, "zero irradiance")


def test_gradients_finite_for_a_grazing_light(packet, base):
    # the key light exactly side-on to the camera: n.l -> 0 over the whole visible terminator
    edit_packet(packet, lambda d: d["photos"][0]["lights"][0].update(position=[60.0, 0.0, 0.0]))
    st, p = _static(packet, base["preset"])
    _assert_finite(*_grads(p, st), "grazing light")
    # grazing view: the silhouette normals are perpendicular to the view; make every point so
    side = eqx.tree_at(lambda s: s.nrm, st, jnp.cross(st.view, jnp.array([0.0, 1.0, 0.0])) /
                       jnp.maximum(jnp.linalg.norm(jnp.cross(st.view, jnp.array([0.0, 1.0, 0.0])), axis=-1,
                                                   keepdims=True), 1e-6))
    _assert_finite(*_grads(p, side), "grazing view")


def test_fit_from_an_absurd_start(base, tmp_path):
    """Also the fit-bounds check (it was tests/test_fit.py::test_bounds_from_absurd_start, a second
    fit of the same scenario): starts at and past the bounds (colour 0, amount and reflection
    strength at their upper bound 100, scatter distance 1000) end finite and inside every bound."""
    start = write_toml(tmp_path / "absurd.toml", _preset_dict(
        name="absurd", diffuse={"color": [0.0, 0.0, 0.0], "softening": 1.0, "softening_distance": 50.0},
        scatter={"distance": 1e3, "pre_tint": [16.0, 0.0, 16.0], "post_tint": [0.0, 0.0, 0.0], "amount": 100.0,
                 "blend": 1.0},
        reflection={"strength": 100.0, "softness": 0.2, "ior": 1.33}))
    out = tmp_path / "fit"
    rc, so, err = run_cli(["fit", base["packet"], "--preset", start, "-o", out, "--max-steps", "3", "--resolution", "0.5"])
    # docs/robustness.md: from this start, --max-steps 3 stops at the step limit; the best
    # parameters seen are written, so exit 0 with a warning
    assert rc == 0 and "Traceback" not in err, (rc, err[-3000:])
    rep = json.loads((out / "fit.json").read_text())
    assert (rep["status"], rep["exit_status"], rep["converged"], rep["result"]) == \
        ("stopped at the step limit", 0, False, "max_steps_reached"), rep
    assert rep["steps"] == 3
    assert "warning" in so + err and "3-step limit" in so + err
    # the best parameters seen are kept: never worse than the start, all finite and in range
    assert rep["loss"]["final"] is not None and math.isfinite(rep["loss"]["final"])
    assert rep["loss"]["final"] <= rep["loss"]["start"] + 1e-9
    from lookdev.io.preset import PARAMS, load_preset

    fitted = load_preset(out / "food.toml")
    for spec in PARAMS:
        v = fitted.values[spec.key]
        assert all(math.isfinite(x) and spec.lo <= x <= spec.hi for x in (v if isinstance(v, tuple) else (v,)))
    for ph in rep["photos"]:
        for k in ("delta_e2000_mean_before", "delta_e2000_mean_after"):
            assert ph[k] is None or math.isfinite(ph[k])
        assert ph["delta_e2000_mean_after"] is not None, ph   # every photo has masked pixels to measure
    # and the fitted preset renders a finite image
    rc, so, err = run_cli(["render", base["packet"], "--photo", "key", "--presets", out, "-o", tmp_path / "r.exr",
                           "--quality", "draft"])
    assert rc == 0, err
    from .conftest import exr_finite

    exr_finite(tmp_path / "r.exr")

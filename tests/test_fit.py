"""lookdev.fit: parameter recovery on packets rendered by lookdev itself, bounds, solvers,
compile counting, fit.json schema, the CLI, unconstrained flagging, input presets kept.

Sizes are tiny (24-32 px, draft statics) so the file stays fast; the truth images come from
``lookdev.render`` with the same quality the fit uses, so a perfect fit exists.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
import trimesh

from lookdev.io import preset as P
from lookdev.extras import synth
from lookdev.cli import main
from lookdev.io.errors import LookdevError
from lookdev.fitting.fitter import SOLVERS, TRACES, fit, select_params
from lookdev.tools.rendering import render

Q = "draft"
CAM0 = {"position": [0.0, 0.0, 60.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0}
CAM1 = {"position": [30.0, 10.0, 50.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0], "fov_y_deg": 30.0}
KEY = [{"kind": "rect", "position": [-40.0, 40.0, 50.0], "look_at": [0.0, 0.0, 0.0], "size": [30.0, 30.0],
        "color": [1.0, 1.0, 1.0], "intensity": 4.0},
       {"kind": "dome", "color": [1.0, 1.0, 1.0], "intensity": 0.1}]
SIDE = [{"kind": "distant", "direction": [0.7, -0.2, -0.5], "color": [1.0, 0.9, 0.8], "intensity": 3.0},
        {"kind": "dome", "color": [0.8, 0.9, 1.0], "intensity": 0.15}]


def truth() -> P.Preset:
    return P.preset_from_dict({
        "format": "lookdev-material/1", "name": "truth", "units": "mm",
        "diffuse": {"color": [0.6, 0.35, 0.2], "softening": 0.3, "softening_distance": 0.8},
        "scatter": {"distance": 2.0, "pre_tint": [1.0, 0.7, 0.5], "post_tint": [1.0, 0.9, 0.8], "amount": 0.6,
                    "blend": 0.3},
        "gummi": {"falloff": [0.2, 0.4, 0.8], "amount": 0.5},
        "reflection": {"strength": 1.0, "softness": 0.2, "ior": 1.33},
        "specular": {"strength": 0.05, "roughness": 0.1}})


def make_packet(folder, presets: dict, objects, size=32):
    photos = [synth.SynthPhoto("key", CAM0, KEY, size=(size, size)),
              synth.SynthPhoto("side", CAM1, SIDE, size=(size, size)),
              synth.SynthPhoto("hold", CAM1, KEY, size=(size, size), role="holdout")]
    synth.write_packet(folder, "recovery", objects, photos)
    for ph in photos:
        ph.image = render(folder, ph.name, presets, quality=Q).picture()   # what the camera sees
    synth.write_packet(folder, "recovery", objects, photos)
    return folder


def ball(r=10.0, at=(0.0, 0.0, 0.0)):
    m = trimesh.creation.icosphere(subdivisions=3, radius=r)
    m.apply_translation(at)
    return m


def perturbed(p: P.Preset, keys, f=0.3) -> P.Preset:
    """Every fitted value moved by +-30 % (alternating signs), kept in range."""
    vals = {}
    for i, k in enumerate(keys):
        v = np.asarray(p.values[k], float)
        vals[k] = v * (1 + f * (1 if i % 2 == 0 else -1) * np.where(np.arange(v.size) % 2 == 0, 1, -0.7).reshape(v.shape))
    return P.with_values(p, vals)


FIT_KEYS = ("diffuse.color", "scatter.distance", "scatter.amount", "scatter.blend", "scatter.pre_tint",
            "scatter.post_tint", "reflection.strength")


@pytest.fixture(scope="module")
def sphere(tmp_path_factory):
    return make_packet(tmp_path_factory.mktemp("sphere"), {"food": truth()}, [synth.SynthObject("ball", ball(), "food")])


@pytest.fixture(scope="module")
def main_fit(sphere, tmp_path_factory):
    start = perturbed(truth(), FIT_KEYS)
    out = tmp_path_factory.mktemp("fit-out")
    before = TRACES["solve"]
    # residual_ss=None: the residual at draft's 2x2, as the truth was rendered, so a perfect fit
    # exists (the default one-sample residual's bias: test_one_sample_residual_bias_shrinks_with_resolution)
    res = fit(sphere, start, params=",".join(FIT_KEYS), max_steps=60, out=out, quality=Q, progress=False,
              residual_ss=None)
    return res, out, TRACES["solve"] - before


def _close(a, b, rel):
    a, b = np.asarray(a, float), np.asarray(b, float)
    return np.all(np.abs(a - b) <= rel * np.abs(b) + 1e-6)


def test_recovery_sphere(main_fit):
    res, _, _ = main_fit
    t = truth()
    assert res.converged, res.result
    flagged = {u.split("/", 1)[1] for u in res.unconstrained}
    # amount * pre_tint * post_tint is all a single-material grid shows: fitted as ONE colour
    # (scatter.color), so nothing is left flagged, and that colour is recovered
    assert flagged == set(), res.unconstrained
    got = res.params["food"]
    must = ("diffuse.color", "scatter.distance", "scatter.blend", "reflection.strength")
    for k in must:
        assert _close(got[k], t.values[k], 0.02), (k, got[k], t.values[k])
    c_true = t.values["scatter.amount"] * np.asarray(t.values["scatter.pre_tint"]) * np.asarray(t.values["scatter.post_tint"])
    assert _close(got["scatter.color"], c_true, 0.02), (got["scatter.color"], c_true)
    assert all(0 < x < 0.02 * c for x, c in zip(res.stderr["food"]["scatter.color"], c_true)), res.stderr["food"]
    # the split rule: amount stays at the start, pre/post keep the start's ratio, their product is the colour
    start = perturbed(truth(), FIT_KEYS).values
    fitted = P.load_preset(main_fit[1] / "food.toml").values
    assert fitted["scatter.amount"] == pytest.approx(start["scatter.amount"], rel=1e-6)
    ratio0 = np.asarray(start["scatter.pre_tint"]) / np.asarray(start["scatter.post_tint"])
    np.testing.assert_allclose(np.asarray(fitted["scatter.pre_tint"]) / np.asarray(fitted["scatter.post_tint"]), ratio0, rtol=1e-5)
    np.testing.assert_allclose(fitted["scatter.amount"] * np.asarray(fitted["scatter.pre_tint"]) *
                               np.asarray(fitted["scatter.post_tint"]), got["scatter.color"], rtol=1e-5)
    for p in res.photos:
        assert p["delta_e2000_mean_after"] < 0.2, p
        assert p["delta_e2000_mean_before"] > p["delta_e2000_mean_after"]


def test_no_recompilation(main_fit):
    res, _, traced = main_fit
    assert res.steps > 3
    assert res.compiles == [1] * len(res.compiles)   # one trace per level, however many steps
    assert traced == len(res.compiles)
    assert res.report["levels"] == [1.0]   # auto: 32 px photos fit in one level


def test_fit_json_schema(main_fit):
    res, out, _ = main_fit
    doc = json.loads((out / "fit.json").read_text())
    for k in ("packet", "seconds", "steps", "result", "slots", "photos", "unconstrained"):
        assert k in doc
    assert doc["result"] in ("successful", "max_steps_reached", "nonfinite") and doc["steps"] == res.steps
    s = doc["slots"]["food"]
    # scatter.amount is not an unknown (the split rule keeps it); scatter.color is
    fitted_keys = (set(FIT_KEYS) - {"scatter.amount"}) | {"scatter.color"}
    assert set(s["params"]) == fitted_keys and set(s["stderr"]) == fitted_keys, set(s["params"])
    assert {p["name"]: p["role"] for p in doc["photos"]} == {"key": "fit", "side": "fit", "hold": "holdout"}
    for p in doc["photos"]:
        assert isinstance(p["delta_e2000_mean_before"], float) and isinstance(p["delta_e2000_mean_after"], float)
    for f in ("food.toml", "loss.png", "key.before.png", "key.after.png", "key.reference.png", "hold.after.png"):
        assert (out / f).stat().st_size > 0, f
    fitted = P.load_preset(out / "food.toml")
    assert fitted.provenance["packet"] == doc["packet"] and "date" in fitted.provenance
    assert _close(fitted.values["scatter.distance"], res.params["food"]["scatter.distance"], 1e-5)
    assert fitted.values["specular.strength"] == truth().values["specular.strength"]  # unfitted: kept


def test_recovery_two_materials(tmp_path):
    bead = P.with_values(truth(), {"diffuse.color": (0.2, 0.5, 0.3), "scatter.distance": 1.0})
    pk = make_packet(tmp_path / "pk", {"food": truth(), "bead": bead},
                     [synth.SynthObject("ball", ball(), "food"), synth.SynthObject("bead", ball(5.0, (12, -5, 6)), "bead")],
                     size=24)
    keys = ("diffuse.color", "scatter.distance")
    res = fit(pk, perturbed(truth(), keys), params=",".join(keys), max_steps=40, quality=Q, progress=False,
              residual_ss=None)   # the truth's own sampling: a perfect fit exists
    # every fitted value of both slots, the scatter distance of each included, must stay constrained
    must = [f"{slot}/{k}" for slot in ("food", "bead") for k in keys]
    assert not set(must) & set(res.unconstrained), res.unconstrained
    for slot, tp in (("food", truth()), ("bead", bead)):
        for k in keys:
            assert _close(res.params[slot][k], tp.values[k], 0.02), (slot, k, res.params[slot][k], tp.values[k])
    assert max(p["delta_e2000_mean_after"] for p in res.photos if p["role"] == "fit") < 0.2


# The fit from an absurd start (every value at or past its bounds ends finite, in range, never worse
# than the start) is tests/robustness/test_numerics.py::test_fit_from_an_absurd_start: one fit, not two.


# The small fits below and the CLI ones fit the same unknowns (the diffuse section) of the same
# packet from the same start: the same compiled programs, compiled once per test run and then
# loaded from the run's compile cache (tests/conftest.py), whichever xdist worker runs them.
DIFFUSE_START = {"diffuse.color": (0.4, 0.5, 0.3)}


@pytest.mark.parametrize("solver", SOLVERS)
def test_solvers_tiny(sphere, solver):
    start = P.with_values(truth(), DIFFUSE_START)
    res = fit(sphere, start, params="diffuse", solver=solver, max_steps=20, quality=Q, progress=False,
              residual_ss=None)   # the truth's own sampling: a perfect fit exists
    assert _close(res.params["food"]["diffuse.color"], truth().values["diffuse.color"], 0.01), res.params
    assert res.report["solver"] == solver


def test_coarse_to_fine_levels(sphere):
    """Forced coarse level: two levels (0.5x then 1x), one compile each, the fine level continues."""
    start = P.with_values(truth(), DIFFUSE_START)
    res = fit(sphere, start, params="diffuse", max_steps=10, quality=Q, progress=False, coarse=True)
    assert res.report["levels"] == [0.5, 1.0] and res.compiles == [1, 1]
    assert len(res.report["steps_per_level"]) == 2 and res.report["steps_per_level"][1] >= 1
    assert _close(res.params["food"]["diffuse.color"], truth().values["diffuse.color"], 0.02), res.params


def _cli_diffuse_fit(sphere, tmp_path, *extra):
    """``lookdev fit`` of the sphere's diffuse keys from DIFFUSE_START: (exit status, fit.json, out)."""
    start = tmp_path / "start.toml"
    P.save_preset(P.with_values(truth(), DIFFUSE_START, name="start"), start)
    out = tmp_path / "out"
    rc = main(["fit", str(sphere), "--preset", str(start), "-o", str(out), "--params", "diffuse", "--max-steps", "20",
               *extra])
    return rc, json.loads((out / "fit.json").read_text()), out


def test_cli_end_to_end(sphere, tmp_path):
    rc, doc, out = _cli_diffuse_fit(sphere, tmp_path, "--export", "mtlx")
    # the photos are renders of truth() and only diffuse.color is off: the fit converges (7 steps), exit 0
    assert rc == 0, (rc, doc["result"], doc["steps"], doc["loss"])
    assert doc["converged"] is True and (doc["status"], doc["exit_status"]) == ("converged", 0)
    assert set(doc["slots"]["food"]["params"]) == {"diffuse.color", "diffuse.softening", "diffuse.softening_distance"}
    assert P.load_preset(out / "food.toml").name == "food"
    # --export mtlx: the fitted preset as MaterialX beside its TOML, reading back equal
    from lookdev.interchange.mtlx import import_mtlx

    (back,) = import_mtlx(out / "food.mtlx")
    assert P.dumps(back) == P.dumps(P.load_preset(out / "food.toml"))


def test_cli_lab_residual_recovers_the_colour(sphere, tmp_path):
    """``--residual lab`` (CIE Lab with CIEDE2000's chroma weight) fits the same truth: the
    diffuse colour within 1 %, and fit.json says which space the residual was in."""
    rc, doc, _ = _cli_diffuse_fit(sphere, tmp_path, "--residual", "lab", "--residual-ss", "quality")
    assert rc == 0, (rc, doc["result"], doc["steps"], doc["loss"])
    assert doc["residual"]["name"] == "lab" and "CIEDE2000" in doc["residual"]["space"]
    assert _close(doc["slots"]["food"]["params"]["diffuse.color"], truth().values["diffuse.color"], 0.01), doc["slots"]
    assert all(p["delta_e2000_mean_after"] < 0.1 for p in doc["photos"]), doc["photos"]


def test_cli_thresholds_set_the_exit_status(sphere, tmp_path, capsys):
    """Exit 1 only for a threshold asked for and missed (the presets are written all the same);
    the same fit within generous thresholds exits 0. 2 steps from a start far off (same problem
    structure as test_cli_end_to_end, so no new compile)."""
    start = tmp_path / "start.toml"
    P.save_preset(P.with_values(truth(), {"diffuse.color": (0.9, 0.1, 0.9)}, name="start"), start)
    base = ["fit", str(sphere), "--preset", str(start), "--params", "diffuse", "--max-steps", "2"]
    assert main(base + ["-o", str(tmp_path / "a"), "--max-holdout-delta-e", "0.01"]) == 1
    doc = json.loads((tmp_path / "a" / "fit.json").read_text())
    assert (doc["status"], doc["exit_status"]) == ("threshold missed", 1), doc["status"]
    assert doc["thresholds"] == {"max_delta_e": None, "max_holdout_delta_e": 0.01}
    assert "holdout photo hold" in doc["reason"] and "--max-holdout-delta-e 0.01" in doc["reason"], doc["reason"]
    assert "--max-delta-e" not in doc["reason"]          # fit photos were not checked
    assert (tmp_path / "a" / "food.toml").is_file()
    assert "holdout photo hold" in capsys.readouterr().err
    worst = max(p["delta_e2000_mean_after"] for p in doc["photos"])
    rc = main(base + ["-o", str(tmp_path / "b"), "--max-delta-e", f"{worst + 0.5:.2f}",
                      "--max-holdout-delta-e", f"{worst + 0.5:.2f}"])
    doc = json.loads((tmp_path / "b" / "fit.json").read_text())
    assert (rc, doc["exit_status"], doc["status"]) == (0, 0, "stopped at the step limit"), doc["reason"]


def test_fit_status_rule():
    """outputs.fit_status: report's pass rule per role, step limit is exit 0, None = not checked."""
    from lookdev.fitting.outputs import fit_status

    rows = [{"name": "a", "role": "fit", "delta_e2000_mean_after": 1.5},
            {"name": "h", "role": "holdout", "delta_e2000_mean_after": 2.5}]
    assert fit_status(rows, "max_steps_reached", 40)["exit_status"] == 0
    assert fit_status(rows, "successful", 40)["status"] == "converged"
    assert fit_status(rows, "max_steps_reached", 40, 2.0, 3.0)["exit_status"] == 0
    assert fit_status(rows, "max_steps_reached", 40, 2.0, 2.5)["exit_status"] == 0     # <= passes, as in report
    out = fit_status(rows, "successful", 40, 1.4, None)
    assert (out["exit_status"], out["status"]) == (1, "threshold missed") and "fit photo a" in out["reason"]
    out = fit_status([{"name": "h", "role": "holdout", "delta_e2000_mean_after": None}], "successful", 40, None, 3.0)
    assert out["exit_status"] == 1 and "no pixel" in out["reason"]


def test_cli_errors(sphere, tmp_path, capsys):
    start = tmp_path / "food.toml"
    P.save_preset(truth(), start)
    text = start.read_text()
    # -o equal to the start preset's folder must not clobber START
    assert main(["fit", str(sphere), "--preset", str(start), "-o", str(tmp_path)]) == 2
    assert start.read_text() == text
    assert "overwrite" in capsys.readouterr().err
    assert main(["fit", str(sphere), "--preset", str(start), "-o", str(tmp_path / "o"), "--params", "scatter.distnce"]) == 2
    err = capsys.readouterr().err
    assert "--params" in err and "scatter.distance" in err


def test_backlit_detection_and_warning(main_fit):
    """The fit warns when no fit photo is backlit (translucency unconstrained); backlit() on the
    reference packets agrees with how they were shot (truth.json)."""
    from pathlib import Path

    from lookdev.fitting.fitter import backlit
    from lookdev.io.packet import load_packet

    res, out, _ = main_fit
    assert any("backlit" in w for w in res.report["warnings"])   # key + side photos only
    assert json.loads((out / "fit.json").read_text())["warnings"] == res.report["warnings"]
    root = Path(__file__).resolve().parent.parent / "references"
    for name in ("potato-sphere", "apple-wedge", "opaque-validation"):
        pk = load_packet(root / name)
        truth = json.loads((root / name / "truth.json").read_text())
        for ph in pk.photos:
            assert backlit(ph, np.zeros(3)) == truth["photos"][ph.name]["backlit"], (name, ph.name)


def test_select_params():
    assert select_params("scatter") == tuple(p.key for p in P.PARAMS if p.section == "scatter")
    assert select_params("diffuse.color, scatter.distance") == ("diffuse.color", "scatter.distance")
    assert "reflection.softness" in select_params(None)
    with pytest.raises(LookdevError, match="--params"):
        select_params("nope")
    with pytest.raises(LookdevError, match="cannot be fitted"):
        select_params("coat.strength")


def test_reference_packet_fits_from_the_generic_preset(tmp_path):
    """The physically based potato-sphere packet (Mitsuba, measured coefficients), at 0.25x
    (40 px) from materials/generic.toml: every photo, the backlit holdout included, ends far
    closer than it started. 15 steps: the fit has settled by then (measured 2026-12-16, mean
    CIEDE2000 after / before: fit 1.40 / 14.1 and 1.67 / 10.9, holdouts 1.55 / 15.1 and
    2.56 / 12.0, at most 0.21x; 30 steps gave 1.35, 2.12, 1.49, 2.52, the same within 0.45; at
    full size the README's 1.46-1.55 / 1.57-2.28)."""
    from pathlib import Path

    root = Path(__file__).resolve().parent.parent
    res = fit(root / "references" / "potato-sphere", root / "materials" / "generic.toml", resolution=0.25,
              max_steps=15, out=tmp_path / "out", progress=False)
    assert {p["name"]: p["role"] for p in res.photos} == {"key-left": "fit", "backlit": "fit",
                                                          "key-right": "holdout", "rim-left": "holdout"}
    for p in res.photos:
        assert p["delta_e2000_mean_after"] < 3.5, p
        assert p["delta_e2000_mean_after"] < 0.35 * p["delta_e2000_mean_before"], p
    assert res.report["warnings"] == []       # a backlit fit photo: no translucency warning
    doc = json.loads((tmp_path / "out" / "fit.json").read_text())
    # amount * pre * post fitted as one colour; every key left unconstrained says why
    assert doc["slots"]["potato"]["products"]["scatter.color"]["fitted"] is True
    assert "scatter.color" in doc["slots"]["potato"]["params"] and "scatter.amount" not in doc["slots"]["potato"]["params"]
    assert set(doc["why_unconstrained"]) == set(doc["unconstrained"]), doc["why_unconstrained"]
    assert all(isinstance(r, str) and len(r) > 10 for r in doc["why_unconstrained"].values())
    assert doc["exit_status"] == 0 and doc["status"] in ("converged", "stopped at the step limit")
    assert doc["residual"] == {"name": "srgb", "space": "sRGB-encoded linear Rec.709", "robust": "sqrt-Cauchy, c = 0.04",
                               "mask": "photo mask AND render coverage >= 0.999", "metric_mask": "photo mask",
                               "supersampling": 1, "images_supersampling": 2}
    assert P.load_preset(tmp_path / "out" / "potato.toml").provenance["packet_name"] == "potato-sphere"


def test_why_unconstrained_reasons():
    """Each flagged key gets the reason that applies, from a Jacobian built by hand: a dead
    column whose scale is ~0, a dead column with no point-like light, two equal columns (only
    their sum is seen), a value at its bound; constrained keys get none."""
    from lookdev.fitting.uncertainty import _uncertainty, why_unconstrained
    from lookdev.fitting.unknowns import Unknown

    rng = np.random.default_rng(0)
    vs = [Unknown("a", "diffuse.color", 0, 0.0, 1.0, False), Unknown("a", "specular.roughness", -1, 0.0, 1.0, False),
          Unknown("b", "specular.roughness", -1, 0.0, 1.0, False), Unknown("a", "reflection.strength", -1, 0.0, 100.0, False),
          Unknown("a", "reflection.ior", -1, 1.0, 3.0, False), Unknown("a", "diffuse.softening", -1, 0.0, 1.0, False)]
    J = rng.normal(size=(200, 6))
    J[:, 1] = J[:, 2] = 0.0                 # roughness: nothing moves
    J[:, 4] = J[:, 3]                       # strength and ior: one direction
    J[:, 5] *= 1e-7                         # softening at its bound, and weak there
    z = np.array([0.0, 0.0, 0.0, 0.5, 0.5, 6.0])   # softening at sigmoid(6): its upper bound
    lo, hi = np.array([v.lo for v in vs]), np.array([v.hi for v in vs])
    unc = _uncertainty(J, rng.normal(size=200) * 1e-3, z, vs, lo, hi, np.zeros(6, bool))
    vals = {("a", "specular.strength"): 0.0, ("b", "specular.strength"): 0.05}
    why = why_unconstrained(vs, unc, z, lambda s, k: vals[(s, k)],
                            {"a": {"point_light": True}, "b": {"point_light": False}})
    assert "diffuse.color" not in why["a"], why
    assert why["a"]["specular.roughness"].startswith("specular.strength is ~0 (0 < 0.02)"), why
    assert why["b"]["specular.roughness"].startswith("no fit photo has a point-like light"), why
    assert "degenerate with a/reflection.ior" in why["a"]["reflection.strength"], why
    assert "degenerate with a/reflection.strength" in why["a"]["reflection.ior"], why
    assert why["a"]["diffuse.softening"].startswith("at its upper bound 1"), why
    for slot in ("a", "b"):   # one reason for every flagged key, none for the others
        assert set(why.get(slot, {})) == {v.key for i, v in enumerate(vs) if v.slot == slot and unc["flagged"][i]}


def test_why_unconstrained_names_the_residual_space():
    """A weak column (sensitivity under its threshold, nothing else applies) is flagged with the
    sensitivity in the residual's units: sRGB by default, Lab/100 for ``--residual lab``."""
    from lookdev.fitting.uncertainty import _uncertainty, why_unconstrained
    from lookdev.fitting.unknowns import Unknown

    rng = np.random.default_rng(1)
    vs = [Unknown("a", "diffuse.color", 0, 0.0, 1.0, False), Unknown("a", "diffuse.softening", -1, 0.0, 1.0, False)]
    J = rng.normal(size=(200, 2)) * np.array([1.0, 1e-5])
    z = np.zeros(2)
    unc = _uncertainty(J, rng.normal(size=200) * 1e-3, z, vs, np.zeros(2), np.ones(2), np.zeros(2, bool))
    for unit in ("sRGB", "Lab/100"):
        why = why_unconstrained(vs, unc, z, lambda s, k: 0.5, {"a": {}}, unit=unit)
        assert set(why["a"]) == {"diffuse.softening"}, why
        assert why["a"]["diffuse.softening"].startswith("the photos barely move it"), why
        assert f"{unit} RMS per unit" in why["a"]["diffuse.softening"], why


def test_holdouts_built_beside_the_solve_match_a_serial_fit(sphere, monkeypatch):
    """With the threads on (the default), a one-level fit builds its holdout statics on a thread
    while the solve runs and renders the before images beside it (fitter.build_levels_later,
    solve._run_level); everything it reports must equal the all-serial fit (no thread at all),
    bit for bit."""
    from lookdev.fitting import fitter as F, solve as S

    start = P.with_values(truth(), DIFFUSE_START)
    monkeypatch.setattr(F, "HOLDOUTS_BESIDE_SOLVE", True)
    monkeypatch.setattr(S, "BEFORE_ON_THREAD", True)
    side = fit(sphere, start, params="diffuse", max_steps=6, quality=Q, progress=False)
    assert side.report["timings"]["static_holdouts_beside_solve"] > 0   # the holdout took the thread path
    monkeypatch.setattr(F, "BUILD_THREADS", 1)
    monkeypatch.setattr(F, "HOLDOUTS_BESIDE_SOLVE", False)
    monkeypatch.setattr(S, "BEFORE_ON_THREAD", False)
    serial = fit(sphere, start, params="diffuse", max_steps=6, quality=Q, progress=False)
    assert "static_holdouts_beside_solve" not in serial.report["timings"]
    assert [r["name"] for r in side.photos] == [r["name"] for r in serial.photos] == ["key", "side", "hold"]
    assert side.losses == serial.losses
    assert np.array_equal(side.params["food"]["diffuse.color"], serial.params["food"]["diffuse.color"])
    assert side.photos == serial.photos   # every error before and after, exposures
    for name, imgs in side.images.items():
        for which, img in imgs.items():
            assert np.array_equal(np.asarray(img), np.asarray(serial.images[name][which])), (name, which)


def test_render_after_a_fit_runs_the_program_the_fit_rendered_with(sphere):
    """The fit's before / after images go through ``shading.shade_jit``, the program ``lookdev
    render`` and ``report`` run, so rendering the fitted presets afterwards traces and compiles
    no shade program (across processes the same module is what JAX's persistent compile cache
    keys on). Before, the fit's images were a program of their own and this compiled jit(shade)."""
    import logging

    import jax

    class Log(logging.Handler):
        def __init__(self):
            super().__init__(logging.DEBUG)
            self.msgs = []

        def emit(self, record):
            self.msgs.append(record.getMessage())

    jax.clear_caches()   # the packet's truth renders compiled shade too
    res = fit(sphere, P.with_values(truth(), DIFFUSE_START), params="diffuse", max_steps=2, quality=Q, progress=False)
    log, logger = Log(), logging.getLogger("jax")
    level = logger.level
    logger.addHandler(log)
    logger.setLevel(logging.DEBUG)
    try:
        with jax.log_compiles(True):
            img = render(sphere, "key", res.presets, quality=Q).image
    finally:
        logger.removeHandler(log)
        logger.setLevel(level)
    assert np.all(np.isfinite(img)) and img.max() > 0
    assert not [m for m in log.msgs if m.startswith("Compiling jit(shade)")], [m[:80] for m in log.msgs]


def _coverages(sphere, name, presets):
    """(photo mask, coverage at one sample per pixel, coverage at draft's 2x2) of photo ``name``."""
    from lookdev.fitting.fitter import residual_settings
    from lookdev.io.packet import load_packet, load_photo_and_mask
    from lookdev.shading import RenderSettings

    pk = load_packet(sphere)
    _, mask = load_photo_and_mask(pk, next(ph for ph in pk.photos if ph.name == name))
    one = render(sphere, name, presets, quality=residual_settings(RenderSettings.named(Q), 1)).coverage
    return mask, one, render(sphere, name, presets, quality=Q).coverage


@pytest.mark.parametrize("residual_ss", [1, None])
def test_residual_supersampling_and_the_images_quality(sphere, residual_ss):
    """The residual shades each fit-photo pixel once by default (fitter.RESIDUAL_SS; None: the
    quality's 2x2); its pixels are those fully covered at draft's 2x2 either way (one sample
    alone calls more rim pixels covered, where the photo mixes food and background), and at one
    sample too. The before / after images, and so fit.json's errors, stay at the quality's
    supersampling: the after image of every photo is ``lookdev render --quality draft`` of the
    written presets, not the one-sample render."""
    from lookdev.fitting.fitter import COVERED, RESIDUAL_SS, residual_settings
    from lookdev.shading import RenderSettings

    assert RESIDUAL_SS == 1
    start = P.with_values(truth(), DIFFUSE_START)
    res = fit(sphere, start, params="diffuse", max_steps=4, quality=Q, progress=False, residual_ss=residual_ss)
    ss = 1 if residual_ss == 1 else 2
    assert res.report["residual"]["supersampling"] == ss and res.report["residual"]["images_supersampling"] == 2
    for row in res.photos:
        name = row["name"]
        after = res.images[name]["after"]
        draft = render(sphere, name, res.presets, quality=Q).picture()
        np.testing.assert_allclose(after, draft, rtol=2e-5, atol=2e-6, err_msg=name)
        one = render(sphere, name, res.presets, quality=residual_settings(RenderSettings.named(Q), 1)).picture()
        assert np.abs(after - one).max() > 1e-2, name   # the one-sample render differs at the rim
        if row["role"] == "fit":
            mask, c1, c2 = _coverages(sphere, name, res.presets)
            in2 = (mask >= COVERED) & (c2 >= COVERED)
            assert ((mask >= COVERED) & (c1 >= COVERED)).sum() > in2.sum()   # the rule matters here
            want = in2 & (c1 >= COVERED) if ss == 1 else in2
            assert row["pixels_fit"] == int(want.sum()) > 0, row


def test_cli_residual_ss_quality(sphere, tmp_path):
    """``lookdev fit --residual-ss quality`` fits the residual at draft's 2x2 (fit.json says so)."""
    rc, doc, _ = _cli_diffuse_fit(sphere, tmp_path, "--residual-ss", "quality", "--max-steps", "3")
    assert rc == 0 and doc["residual"]["supersampling"] == 2 and doc["residual"]["images_supersampling"] == 2


def test_one_sample_residual_bias_shrinks_with_resolution(tmp_path):
    """The default residual shades a pixel's centre where the truth photo averages draft's 2x2
    supersamples: a sampling bias, not a model error. Measured on this sphere (diffuse keys from
    DIFFUSE_START; worst channel of diffuse.color): 1.46 % at 32 px, 0.60 % at 64 px, 0.27 % at
    128 px, and 0.001 % with ``residual_ss=None`` at every size. It must halve as the resolution
    doubles and stay under 1 % at 64 px."""
    start = P.with_values(truth(), DIFFUSE_START)
    want = np.asarray(truth().values["diffuse.color"])
    err = {}
    for size in (32, 64):
        pk = make_packet(tmp_path / f"s{size}", {"food": truth()}, [synth.SynthObject("ball", ball(), "food")], size=size)
        res = fit(pk, start, params="diffuse", max_steps=20, quality=Q, progress=False)
        assert res.report["residual"]["supersampling"] == 1
        err[size] = float(np.max(np.abs(np.asarray(res.params["food"]["diffuse.color"]) / want - 1)))
    assert err[64] < 0.01 and err[64] < 0.6 * err[32], err

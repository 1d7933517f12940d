"""The fit's named steps, each on its own and without a solve (fitting.fitter, fitting.unknowns)."""
import numpy as np
import pytest

from lookdev.fitting import fitter, unknowns
from lookdev.io.errors import LookdevError
from lookdev.io.preset import SPECS, load_preset, parse_binds

REF = "references/potato-sphere"


@pytest.fixture(scope="module")
def plan():
    return fitter.plan_fit(REF, "materials/generic.toml")


def test_plan_checks_inputs_and_chooses_levels(plan):
    assert plan.slots == ("potato",) and plan.keys == unknowns.default_keys(2) + unknowns.DEPTH_KEYS   # the default second lobe and depth tint
    assert plan.scales == [1.0]            # 160 px photos: no coarse level
    assert plan.warnings == []             # the backlit photo is a fit photo
    assert {p.name for p in plan.fit_photos} == {"key-left", "backlit"}
    assert fitter.plan_fit(REF, "materials/generic.toml", resolution=2.0, coarse=None).scales == [1.0, 2.0]
    with pytest.raises(LookdevError, match="--bind names slot 'nope'"):
        fitter.plan_fit(REF, "materials/generic.toml", bind={"nope": "materials/generic.toml"})
    with pytest.raises(LookdevError, match="unknown solver"):
        fitter.plan_fit(REF, "materials/generic.toml", solver="newton")


def test_unknowns_start_at_the_preset_and_map_back(plan):
    unk = fitter.make_unknowns(plan, {"potato"})
    # potato has its own scatter grid: amount * pre_tint * post_tint is one RGB unknown
    # (unknowns.PRODUCT_KEY) in place of the three keys' 7 components, and so is lobe 2's
    in_product = {k for of in unknowns.PRODUCT_KEYS.values() for k in of}
    n = sum(SPECS[k].size for k in plan.keys if k not in in_product) + 3 + 3
    assert len(unk.vars) == n and unk.z0.shape == (n,) and unk.unseen == []
    assert [v.comp for v in unk.vars if v.key == unknowns.PRODUCT_KEY] == [0, 1, 2]
    assert [v.comp for v in unk.vars if v.key == "scatter2.color"] == [0, 1, 2]
    assert not any(v.key in in_product for v in unk.vars)
    start = plan.work["potato"].converted("mm").values
    back = unk.params_at(unk.z0, 1)
    s = 1.0 / (1.0 + np.exp(unknowns.Z_SIG))   # bounded starts are kept sigmoid(+-7) inside their range
    for k in plan.keys:
        sp = SPECS[k]
        want = np.asarray(start[k], np.float64)
        if sp.hi != float("inf"):
            want = np.clip(want, sp.lo + s * (sp.hi - sp.lo), sp.hi - s * (sp.hi - sp.lo))
        np.testing.assert_allclose(np.asarray(back[k][0]), want, rtol=1e-4, atol=1e-6, err_msg=k)
    # a slot no fit pixel shows gets no unknowns
    none = fitter.make_unknowns(plan, set())
    assert none.vars == [] and none.unseen == ["potato"]


def test_reparametrisation_is_bounded_and_inverts():
    lo, hi = np.array([0.0, 0.5]), np.array([1.0, 1.0])
    is_log = np.array([False, True])
    z = np.array([-40.0, 60.0])
    p = unknowns.from_z(z, lo, hi, is_log)
    assert np.all(np.isfinite(p)) and 0.0 <= p[0] <= 1.0 and p[1] > 0.5
    u = unknowns.Unknown("s", "diffuse.softening", -1, 0.0, 1.0, False)
    assert unknowns.from_z(np.array(unknowns._to_z(0.3, u)), 0.0, 1.0, False) == pytest.approx(0.3)


def test_level_settings_and_binds():
    coarse, last = fitter.level_settings("final", False), fitter.level_settings("final", True)
    assert coarse.ss == 2 and coarse.grid == 48 and last.ss == 3 and last.grid == 64
    b = parse_binds(["food=a.toml", "pk:veg=b.toml"])
    assert b == {"*": {"food": __import__("pathlib").Path("a.toml"), "pk:veg": __import__("pathlib").Path("b.toml")}}
    assert load_preset("materials/generic.toml").name == "generic"


def test_an_unseen_slot_is_written_as_its_start():
    """A slot no fit pixel shows (ketchup-dollop's board) gets no unknowns, so its written preset
    is its start preset: not plan.work's copy with the fitted sections, lobe 2 and bounce switched
    on. The food slot beside it does get the default fit's [scatter2] and [bounce]."""
    plan = fitter.plan_fit("references/ketchup-dollop", "materials/generic.toml",
                           bind={"board": "materials/reference-slots/board.toml"})
    assert "board" in plan.slots and plan.extensions["bounce"] and plan.extensions["lobes"] == 2
    unk = fitter.make_unknowns(plan, {"ketchup"})
    assert unk.unseen == ["board"]
    vals = unknowns.from_z(unk.z0, unk.lo, unk.hi, unk.is_log)
    unc = {"values": vals, "stderr": np.zeros_like(vals), "flagged": np.zeros(len(vals), bool)}
    presets, params, _, _, _ = fitter.fitted_presets(plan, unk, unc, [], "lm", "successful", "2026-12-16")
    board, start = presets["board"], plan.starts["board"]
    assert board.sections == start.sections and "scatter2" not in board.sections and "bounce" not in board.sections
    assert set(board.values) == set(start.values)
    for k, v in start.values.items():
        np.testing.assert_array_equal(np.asarray(board.values[k]), np.asarray(v), err_msg=k)
    assert params["board"] == {} and "not_fitted" in board.provenance
    assert {"scatter2", "bounce"} <= presets["ketchup"].sections
    # and fit.json's extensions name only the fitted slot
    ext = fitter._seen_extensions(plan.extensions, unk.unseen)
    assert "board" in plan.extensions["lobe_start"] and ext["lobe_start"].keys() == {"ketchup"}
    assert ext["depth_tint"].keys() <= {"ketchup"} and ext["bounce"] is True and ext["lobes"] == 2

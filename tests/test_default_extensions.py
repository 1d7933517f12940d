"""The default fit's extensions (issue #13) against the path-traced reference they were made for.

The default fit adds a second scatter lobe (``unknowns.lobe_start``; d'Eon & Luebke 2007: a
diffusion profile is a few Gaussians, each with its own RGB weight). Chicken diffuses red
about 12 mm and blue about 2 mm (course notes; references/chicken-slab is Jensen 2001's
Chicken1 path traced by Mitsuba 3), which one uniform-tint lobe cannot show, so on the held-out
photo the default two-lobe fit must beat the one-lobe fit (``--lobes 1``) of the same packet,
same start, same steps, by a stated margin.
"""
from __future__ import annotations

from pathlib import Path

import pytest

from lookdev.fitting.fitter import fit

ROOT = Path(__file__).resolve().parents[1]
PACKET = ROOT / "references" / "chicken-slab"
# 80 px photos, the default step limit. Measured (README "Fit quality"): holdout one lobe 5.65, two
# lobes 4.44 (margin 1.21). At 0.25x and 15 steps the fits stop before lobe 2 pays (5.68 vs 5.95).
RES = 0.5
MARGIN = 0.8              # the measured 1.21 with slack


def _holdout(res) -> float:
    (row,) = [p for p in res.photos if p["role"] == "holdout"]
    return row["delta_e2000_mean_after"]


@pytest.fixture(scope="module")
def fits():
    kw = dict(resolution=RES, progress=False)
    return {n: fit(PACKET, ROOT / "materials" / "generic.toml", lobes=n, **kw) for n in (1, 2)}


def test_two_lobe_default_fit_beats_one_lobe_on_chicken_holdout(fits):
    one, two = fits[1], fits[2]
    assert two.report["extensions"]["lobes"] == 2 and one.report["extensions"]["lobes"] == 1
    assert "scatter2" in two.presets["chicken"].sections and "scatter2" not in one.presets["chicken"].sections
    assert _holdout(two) < _holdout(one) - MARGIN, (_holdout(one), _holdout(two))
    # lobe 2 is its own product, reported with standard errors, and it is not switched off
    se = two.stderr["chicken"]
    assert len(se["scatter2.color"]) == 3 and se["scatter2.distance"] > 0
    assert min(two.params["chicken"]["scatter2.color"]) > 0

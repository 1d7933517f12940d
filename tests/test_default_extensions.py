"""The default fit's second scatter lobe (issue #13) against the path-traced reference it was made for.

The default fit adds a second scatter lobe (``unknowns.lobe_start``; d'Eon & Luebke 2007: a
diffusion profile is a few Gaussians, each with its own RGB weight). Chicken diffuses red
about 12 mm and blue about 2 mm (course notes; references/chicken-slab is Jensen 2001's
Chicken1 path traced by Mitsuba 3), which one uniform-tint lobe cannot show.

The two presets are the full-resolution fits of chicken-slab from ``materials/generic.toml``
(``benchmarks/fit.py references/chicken-slab --lobes 1`` and the default, two lobes; README "Fit
quality": holdout 5.48 and 4.35). Rendering them is the test (a fit at a size that shows the
difference costs minutes): on the held-out photo, which neither fit saw, the two-lobe look must
beat the one-lobe look by a stated margin, and with lobe 2 switched off the two-lobe preset
must lose that lead (so the gain is lobe 2's light, drawn by the renderer's lobe sum).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lookdev.io.packet import load_packet, load_photo_and_mask
from lookdev.io.preset import load_preset
from lookdev.tools.gallery import one_lobe
from lookdev.tools.metrics import compare
from lookdev.tools.rendering import RenderCache, render

ROOT = Path(__file__).resolve().parents[1]
PACKET = ROOT / "references" / "chicken-slab"
# measured (draft quality, full 160 px, this test): one lobe 5.50, two lobes 4.43, the two-lobe
# preset without lobe 2 20.5
MARGIN = 0.8


@pytest.fixture(scope="module")
def holdout_errors():
    pk = load_packet(PACKET)
    (ph,) = [p for p in pk.photos if p.role == "holdout"]
    photo, mask = load_photo_and_mask(pk, ph)
    two = load_preset(ROOT / "materials" / "lobes" / "chicken-two-lobe.toml")
    looks = {"one": load_preset(ROOT / "materials" / "lobes" / "chicken-one-lobe.toml"), "two": two,
             "two without lobe 2": one_lobe(two)}
    cache = RenderCache()
    return {n: compare(photo, render(pk, ph.name, {"chicken": p}, quality="draft", cache=cache).picture(),
                       mask).delta_e2000_mean for n, p in looks.items()}


def test_two_lobe_fit_beats_one_lobe_on_the_chicken_holdout(holdout_errors):
    e = holdout_errors
    assert e["two"] < e["one"] - MARGIN, e
    assert e["two without lobe 2"] > e["two"] + MARGIN, e
    assert np.isfinite(list(e.values())).all()

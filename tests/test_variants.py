"""Cooked / rotten variants, measured on renders (48 px, draft quality) with independent colour code.

Colour is measured in CIE LCh (lookdev.metrics.linear_to_lab, colour-science's CIELab), not in
the Oklab space the rules use, on the mean a*/b* of fully covered food pixels.
"""
from pathlib import Path

import numpy as np
import pytest

from lookdev.io.errors import LookdevError
from lookdev.tools.gallery import Rig, quality_settings
from lookdev.tools.metrics import linear_to_lab
from lookdev.io.preset import load_preset, with_values
from lookdev.tools.variants import RULES, load_rules, make_variant, make_variants, write_variants

MAT = Path(__file__).resolve().parent.parent / "materials"
PX = 48
TS = (0.0, 0.5, 1.0)


# small, fast settings: every test render shares one packet per rig (one set of shadow maps, one compile)
FAST = quality_settings("preview")  # small shadow maps, few dome directions, 2x2 supersampling


@pytest.fixture(scope="module")
def rig():
    with Rig(FAST) as r:
        yield r


def lch(img, mask):
    """Mean CIE L*, C*, h (deg) of the food pixels: hue and chroma of the mean a*, b*."""
    lab = linear_to_lab(img[mask])
    a, b = lab[:, 1].mean(), lab[:, 2].mean()
    return lab[:, 0].mean(), float(np.hypot(a, b)), float(np.degrees(np.arctan2(b, a)) % 360)


def hue_dist(h, c):
    return abs((h - c + 180) % 360 - 180)


def hue_of_rgb(rgb):
    lab = linear_to_lab(np.asarray(rgb, np.float64))
    return float(np.degrees(np.arctan2(lab[2], lab[1])) % 360)


def render(rig, p, rigkind="gallery", shape="sphere"):
    """(image (PX,PX,3) linear, food-pixel mask (PX,PX) bool: fully covered pixels)."""
    r = rig.results(p, PX, 1, rigkind, shape)[0]
    return r.image, r.coverage > 0.999


def strip_highlights(p):
    ch = {"reflection.strength": 0.0, "specular.strength": 0.0}
    if "coat" in p.sections:
        ch["coat.strength"] = 0.0
    return with_values(p, ch)


# ----------------------------------------------------------------------------- t = 0

def test_t0_is_the_parent_exactly(rig):
    parent = load_preset(MAT / "tomato.toml")
    for to in ("cooked", "rotten"):
        v = make_variant(parent, to, 0.0)
        assert v.values == parent.values and v.sections == parent.sections
        assert v.provenance["parent"] == "tomato" and v.provenance["direction"] == to and v.provenance["t"] == 0.0
    a, _ = render(rig, parent)
    with Rig(FAST) as other:  # a fresh cache and packet: the static data is rebuilt too
        b, _ = render(other, make_variant(parent, "cooked", 0.0))
    assert np.array_equal(a, b)


# ----------------------------------------------------------------------------- cooked

def test_cooked_hue_moves_monotonically_toward_brown(rig):
    target = hue_of_rgb(RULES.cooked.palette_target)
    for name in ("strawberry", "leek"):
        parent = load_preset(MAT / f"{name}.toml")
        d = []
        for t in TS:
            img, m = render(rig, make_variant(parent, "cooked", t))
            d.append(hue_dist(lch(img, m)[2], target))
        assert d[0] > d[1] + 1.0 > d[2] + 2.0, (name, d)


def test_cooked_together_family_converges(rig):
    fam = [load_preset(MAT / f"{n}.toml") for n in ("strawberry", "leek", "lemon")]
    spread_h, spread_c = [], []
    for t in TS:
        hs, cs = [], []
        for p in fam:
            img, m = render(rig, make_variant(p, "cooked", t, family=fam, together=True))
            _, c, h = lch(img, m)
            hs.append(h)
            cs.append(c)
        hs = np.radians(hs)
        spread_h.append(float(np.degrees(np.sqrt(-2 * np.log(np.hypot(np.cos(hs).mean(), np.sin(hs).mean()))))))
        spread_c.append(float(np.std(cs)))
    assert spread_h[0] > spread_h[1] > spread_h[2], spread_h
    assert spread_c[0] > spread_c[2], spread_c
    # members cooked together share one coat
    vs = [make_variant(p, "cooked", 1.0, family=fam, together=True) for p in fam]
    assert len({tuple(v.values[k] for k in ("coat.strength", "coat.softness", "coat.ior")) for v in vs}) == 1


# ----------------------------------------------------------------------------- rotten

def _highlight(rig, p):
    """The key softbox's reflection alone: render minus the same render with highlights off (key-only rig)."""
    img, _ = render(rig, p, rigkind="key")
    base, _ = render(rig, strip_highlights(p), rigkind="key")
    return np.clip(img - base, 0, None).mean(-1)


def _spread(h):
    """Energy-weighted radius (pixels) of the highlight about its centroid: a sharp-edged wet card
    reflection keeps its energy in a compact shape; soft (waxy) edges and pits spread it out."""
    w = h / h.sum()
    Y, X = np.indices(h.shape)
    cy, cx = (w * Y).sum(), (w * X).sum()
    return float(np.sqrt((w * ((Y - cy) ** 2 + (X - cx) ** 2)).sum()))


def test_rotten_highlights_fall_and_soften(rig):
    for name in ("tomato",):
        parent = load_preset(MAT / f"{name}.toml")
        e, w = [], []
        for t in TS:
            h = _highlight(rig, make_variant(parent, "rotten", t))
            e.append(float(h.sum()))
            w.append(_spread(h))
        assert e[0] > e[1] > e[2] and e[2] < 0.5 * e[0], (name, e)
        assert w[0] < w[1] < w[2] and w[2] > 2 * w[0], (name, w)


def _central(mask, frac=0.7):
    """The camera-facing middle of the silhouette (no rim): within frac of the disc radius."""
    yy, xx = np.nonzero(mask)
    cy, cx, r = yy.mean(), xx.mean(), np.sqrt(mask.sum() / np.pi)
    Y, X = np.indices(mask.shape)
    return mask & (np.hypot(Y - cy, X - cx) < frac * r)


def test_rotten_backlit_scatter_reach_falls(rig):
    """Backlit sphere (one soft rect straight behind it): light carried to the camera-facing side."""
    for name in ("grape-green", "strawberry"):
        parent = load_preset(MAT / f"{name}.toml")
        reach = []
        for t in TS:
            img, m = render(rig, make_variant(parent, "rotten", t), rigkind="backlit", shape="sphere")
            reach.append(float(img[_central(m)].mean()))
        assert reach[0] > reach[1] > reach[2], (name, reach)
        assert reach[2] < 0.7 * reach[0], (name, reach)


def test_rotten_red_to_brick_green_to_yellow(rig):
    brick = hue_of_rgb(RULES.rotten.brick_red)
    red = load_preset(MAT / "strawberry.toml")
    d = [hue_dist(lch(*render(rig, make_variant(red, "rotten", t)))[2], brick) for t in TS]
    assert d[0] > d[1] > d[2], d
    green = load_preset(MAT / "grape-green.toml")
    h = [lch(*render(rig, make_variant(green, "rotten", t)))[2] for t in TS]
    assert h[0] > h[1] > h[2] and h[2] > 60.0, h  # toward yellow (CIE hue ~ 90), not past it into orange


def test_rotten_palette_becomes_more_uniform():
    from lookdev.tools.variants import lin709_to_oklab

    fam = [load_preset(MAT / f"{n}.toml") for n in ("strawberry", "leek", "lemon", "carrot")]

    def spread(ps):
        lab = np.array([lin709_to_oklab(p.values["diffuse.color"]) for p in ps])
        return float(np.linalg.norm(lab - lab.mean(0), axis=1).mean())

    s = [spread([make_variant(p, "rotten", t, family=fam) for p in fam]) for t in TS]
    assert s[0] > s[1] > s[2], s


# ----------------------------------------------------------------------------- API, files, rules

def test_make_variants_steps_and_names():
    vs = make_variants([MAT / "leek.toml", MAT / "carrot.toml"], "cooked", steps=5)
    assert [round(t, 2) for _, t in vs[:5]] == [0.0, 0.25, 0.5, 0.75, 1.0]
    assert vs[2][0].name == "leek-cooked-050" and vs[9][0].name == "carrot-cooked-100"
    assert vs[9][0].values["browning.amount"] > 0 and "coat" in vs[9][0].sections
    with pytest.raises(LookdevError):
        make_variants([MAT / "leek.toml"], "burnt")


def test_rules_file(tmp_path):
    f = tmp_path / "r.toml"
    f.write_text("[rotten]\ndimple = 0.2\nbrick_red = [0.3, 0.1, 0.05]\n")
    r = load_rules(f)
    assert r.rotten.dimple == 0.2 and r.cooked == RULES.cooked
    v = make_variant(load_preset(MAT / "leek.toml"), "rotten", 1.0, rules=r)
    assert v.values["surface.dimple"] == pytest.approx(0.2) and v.provenance["rules"] == str(f)
    f.write_text("[rotten]\ndimpel = 0.2\n")
    with pytest.raises(LookdevError, match="dimpel"):
        load_rules(f)


def test_cli_writes_presets_strip_and_turntable(tmp_path):
    from lookdev.tools.checks import presets_check
    from lookdev.cli import main

    out = tmp_path / "v"
    rc = main(["variants", str(MAT / "grape-green.toml"), "--to", "rotten", "--steps", "2", "--turntable", "2",
               "--size", str(PX), "--quality", "preview", "-o", str(out)])
    assert rc == 0
    files = sorted(out.glob("*.toml"))
    assert [f.name for f in files] == ["grape-green-rotten-000.toml", "grape-green-rotten-100.toml"]
    assert presets_check(files)
    assert (out / "strip.png").stat().st_size > 0
    assert sorted(p.name for p in (out / "turntable").glob("*.png")) == [
        "grape-green-t000-f00.png", "grape-green-t000-f01.png", "grape-green-t100-f00.png", "grape-green-t100-f01.png"]
    # a missing rules file is unusable input: exit 2, nothing written
    rc = main(["variants", str(MAT / "leek.toml"), "--to", "cooked", "--steps", "1", "-o", str(tmp_path / "w"),
               "--rules", str(tmp_path / "missing.toml")])
    assert rc == 2 and not (tmp_path / "w").exists()

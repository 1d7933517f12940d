"""Rough (GGX) card reflection, ``[reflection] roughness`` (issue #13), against Mitsuba 3.

The reference packets' wet layer is a GGX dielectric (references/build.py: ``roughplastic``, black
base, ior 1.3, alpha = the recipe's roughness, ``path`` max_depth 2). The seed's mirror cards
reflect a rect light at its full radiance times F(n.v) whatever the roughness: on
chicken-slab's backlit rim-back photo, where the top face mirrors the rect light at grazing,
they measured 3.5x the reference's reflection (mean luminance 0.357 against 0.102 at strength
1, ior 1.3). ``cards.rough_card_reflection`` integrates each rect card with the GGX BRDF and
must match Mitsuba's own render of that reflection pass.
"""
from __future__ import annotations

import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lookdev import shading
from lookdev.geometry.scene import build_scene
from lookdev.io.packet import load_packet
from lookdev.io.preset import load_preset, to_dict, with_values
from lookdev.shading import cards as C
from lookdev.shading import model

ROOT = Path(__file__).resolve().parents[1]
PACKET = ROOT / "references" / "chicken-slab"
SCALE = 0.4   # 64 x 64 of the 160 x 160 photo
LUMA = np.array([0.2126, 0.7152, 0.0722])


def _inner(cov: np.ndarray, px: int = 2) -> np.ndarray:
    m = cov >= 0.999
    for _ in range(px):
        p = np.pad(m, 1, constant_values=False)
        m = m & p[:-2, 1:-1] & p[2:, 1:-1] & p[1:-1, :-2] & p[1:-1, 2:]
    return m


@pytest.fixture(scope="module")
def rim_back():
    """(mitsuba reflection pass, lookdev reflection layer rough, mirror, inner mask) on rim-back."""
    pytest.importorskip("mitsuba")
    sys.path.insert(0, str(ROOT))
    from lookdev.extras import mitsuba_bridge as mb
    from references import build as rb

    pk = load_packet(PACKET)
    ph = pk.photo("rim-back")
    recipe = {r["name"]: r for r in rb.RECIPES}["chicken-slab"]
    (_, bs, inter, integ, _), = [p for p in rb.passes_for(recipe) if p[0] == "reflection"]
    d = mb.photo_to_mitsuba_dict(PACKET, ph.name, bsdfs=bs, interiors=inter, integrator=integ, spp=64)
    d["sensor"]["film"]["width"] = d["sensor"]["film"]["height"] = int(round(160 * SCALE))
    ref = mb.render_mitsuba(d, 64, seed=5)
    # the reference's wet layer in lookdev's terms: alpha 0.2 (truth.json roughness), ior 1.3, strength 1
    base = with_values(load_preset(ROOT / "materials" / "generic.toml"),
                       {"reflection.strength": 1.0, "reflection.ior": 1.3, "specular.strength": 0.0})
    pre = {"chicken": with_values(base, {"reflection.roughness": 0.2})}
    st = shading.build_static(pk, build_scene(pk), ph, pre, "draft", scale=SCALE)
    out = {}
    for name, rough in (("rough", 0.2), ("mirror", 0.0)):   # a slot at 0 shades the mirror cards
        params = shading.preset_params({"chicken": with_values(base, {"reflection.roughness": rough})}, st, pk.units)
        t = model.shade_terms(params, st)
        out[name] = np.asarray(model.resolve(t["cards"] + t["specular"], st))
    return ref, out["rough"], out["mirror"], _inner(np.asarray(shading.coverage(st)))


def test_rough_cards_match_mitsuba_ggx_reflection(rim_back):
    ref, rough, mirror, m = rim_back
    y_ref, y_rough, y_mirror = (float((im @ LUMA)[m].mean()) for im in (ref, rough, mirror))
    # measured: Mitsuba 0.102, rough cards 0.105, mirror cards 0.357 (full size, 64 spp)
    print(f"rim-back reflection, mean luminance over {int(m.sum())} px: mitsuba {y_ref:.4f}, rough {y_rough:.4f}, "
          f"mirror {y_mirror:.4f}")
    assert abs(y_rough - y_ref) < 0.15 * y_ref
    assert y_mirror > 2.5 * y_ref          # the seed's mirror cards: what the rough ones fix
    # per pixel too (Mitsuba at 64 spp is noisy: compare 4x4 block means)
    blk = lambda im: (im @ LUMA * m).reshape(16, 4, 16, 4).sum((1, 3)) / np.maximum(m.reshape(16, 4, 16, 4).sum((1, 3)), 1)  # noqa: E731
    full = m.reshape(16, 4, 16, 4).all((1, 3))
    err = np.abs(blk(rough) - blk(ref))[full].mean()
    assert err < 0.25 * y_ref, err


def test_rough_cards_gradients_and_off_is_the_seed():
    """Finite-difference gradients in strength, ior and roughness; roughness 0 (absent) is the
    seed's program: not in used_terms, not written, and the render is bit-identical."""
    card = C.make_card("rect", (0.0, 30.0, -90.0), (0.0, -30.0, 90.0), (0, 1, 0), (60.0, 30.0), (15.0, 15.0, 15.0))
    p = jnp.array([[0.0, 5.0, 0.0], [5.0, 5.0, 8.0], [-5.0, 0.0, 13.0]], jnp.float32)
    n = jnp.array([[0.0, 1.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], jnp.float32)
    v = jnp.array([[0.0, 0.34, 0.94]] * 3, jnp.float32)
    v = v / jnp.linalg.norm(v, axis=-1, keepdims=True)

    def f(x):
        return C.rough_card_reflection((card,), p, n, v, x[0] * jnp.ones(3), jnp.full(3, 0.2), x[1] * jnp.ones(3),
                                       x[2] * jnp.ones(3)).sum()

    x0 = jnp.array([1.0, 1.3, 0.25], jnp.float32)
    g = jax.grad(f)(x0)
    for i in range(3):
        e = jnp.zeros(3).at[i].set(1e-3)
        fd = (f(x0 + e) - f(x0 - e)) / 2e-3
        assert np.isfinite(float(g[i])) and abs(float(g[i]) - float(fd)) <= 0.02 * abs(float(fd)) + 1e-4, (i, g, fd)

    # absent and 0 are the seed's program: no rough term to trace, nothing written (the render is
    # then bit-identical to the renderer before the key: np.array_equal measured on chicken-slab)
    gen = load_preset(ROOT / "materials" / "generic.toml")
    zero = with_values(gen, {"reflection.roughness": 0.0})
    assert "roughness" not in to_dict(zero)["reflection"]
    for pre in (gen, zero):
        assert shading.static.ROUGH not in shading.used_terms({"chicken": pre})
    assert shading.static.ROUGH in shading.used_terms({"chicken": with_values(gen, {"reflection.roughness": 0.2})})

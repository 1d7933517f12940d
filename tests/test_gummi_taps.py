"""``gummi.thickness_at``'s box of bilinear taps against the definition, tap by tap in numpy.

The renderer evaluates the box as an outer product of two tent sums over the texels under it
(each texel read once); this checks that it equals the mean over taps x taps bilinear lookups
of T(z) = sum_k inside_k * clip(z - t_k, 0, t_{k+1} - t_k), clamped at the map's edges.
"""
import numpy as np
import pytest

from lookdev.shading import gummi as G


def _reference(tmap, uv, z, blur, taps):
    K, H, W = tmap.depth.shape
    off = (np.arange(taps) / (taps - 1) - 0.5) * blur if blur > 0 and taps > 1 else np.zeros(1)
    acc = np.zeros(len(z))
    for a in off:
        for b in off:
            x = uv[:, 0] * W - 0.5 + a
            y = uv[:, 1] * H - 0.5 + b
            x0, y0 = np.floor(x), np.floor(y)
            fx, fy = x - x0, y - y0
            for ox, oy, w in ((0, 0, (1 - fx) * (1 - fy)), (1, 0, fx * (1 - fy)), (0, 1, (1 - fx) * fy), (1, 1, fx * fy)):
                c = np.clip(x0 + ox, 0, W - 1).astype(int)
                r = np.clip(y0 + oy, 0, H - 1).astype(int)
                t = tmap.depth[:, r, c].astype(np.float64)
                t_next = np.concatenate([t[1:], np.full((1, len(z)), 1e30)])
                seg = np.clip(z[None] - t, 0.0, np.maximum(t_next - t, 0.0))
                acc += w * np.sum(tmap.inside[:, r, c] * seg, axis=0)
    return acc / len(off) ** 2


@pytest.fixture(scope="module")
def tmap():
    # three random layers per texel (enter, leave, enter) on a 9 x 7 map; some texels empty
    rng = np.random.default_rng(3)
    d = np.sort(rng.uniform(1.0, 10.0, size=(3, 7, 9)), axis=0)
    d[:, rng.random((7, 9)) < 0.2] = np.inf
    front = np.zeros(d.shape, bool)
    front[0], front[2] = True, True
    return G.build_thickness_map(d, front & np.isfinite(d))


@pytest.mark.parametrize("blur,taps", [(0.0, 4), (1.0, 4), (2.5, 3), (1.7, 6), (8.0, 5)])
def test_tap_box_equals_the_definition(tmap, blur, taps):
    rng = np.random.default_rng(int(blur * 10) + taps)
    uv = rng.uniform(-0.1, 1.1, size=(500, 2))        # outside [0,1] too: edge clamping
    z = rng.uniform(0.0, 12.0, size=500)
    got = G.thickness_at(tmap, uv, z, blur=blur, taps=taps)
    want = _reference(tmap, uv, z, blur, taps)
    assert want.max() > 1.0
    np.testing.assert_allclose(got, want, atol=2e-5 * want.max())

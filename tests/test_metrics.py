"""lookdev.metrics against colour-science and scikit-image called directly, and against hand-written truth."""
import colour
import numpy as np
import pytest
from skimage.metrics import structural_similarity

from lookdev.tools import metrics
from lookdev.io.errors import LookdevError
from lookdev.io.images import srgb_encode

# ITU-R BT.709 / sRGB primaries, D65: linear RGB -> XYZ (IEC 61966-2-1, 4 decimals), written out
# here so the Lab conversion is checked against numbers that do not come from our code path.
M709 = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])


def _images(seed=0, h=24, w=20):
    rng = np.random.default_rng(seed)
    a = (rng.random((h, w, 3)) * 0.6 + 0.02).astype(np.float32)
    b = np.clip(a * np.float32(1.08) + rng.normal(0, 0.02, a.shape).astype(np.float32), 0, None).astype(np.float32)
    return a, b


def test_white_and_grey_lab():
    assert np.allclose(metrics.linear_to_lab(np.ones(3)), [100.0, 0.0, 0.0], atol=1e-6)
    # 18 % grey: L* = 116 * 0.18^(1/3) - 16
    assert metrics.linear_to_lab(np.full(3, 0.18))[0] == pytest.approx(116 * 0.18 ** (1 / 3) - 16, abs=1e-6)
    # negatives are clamped to 0 -> black
    assert np.allclose(metrics.linear_to_lab(np.array([-0.1, -0.2, 0.0])), 0.0, atol=1e-9)


def test_lab_matches_hand_matrix():
    a, _ = _images()
    xyz = a.astype(np.float64) @ M709.T
    lab = colour.XYZ_to_Lab(xyz, illuminant=np.array([0.3127, 0.3290]))
    assert np.abs(metrics.linear_to_lab(a) - lab).max() < 0.02  # the 4-decimal matrix rounding


def test_delta_e_agrees_with_colour_science():
    a, b = _images(1)
    lab_a = colour.XYZ_to_Lab(a.astype(np.float64) @ M709.T, illuminant=np.array([0.3127, 0.3290]))
    lab_b = colour.XYZ_to_Lab(b.astype(np.float64) @ M709.T, illuminant=np.array([0.3127, 0.3290]))
    direct = colour.delta_E(lab_a, lab_b, method="CIE 2000")
    mine = metrics.delta_e2000(a, b)
    assert mine.shape == a.shape[:2]
    assert np.abs(mine - direct).max() < 0.02
    mask = np.zeros(a.shape[:2], bool)
    mask[3:17, 4:15] = True
    c = metrics.compare(a, b, mask)
    exact = np.asarray(colour.delta_E(metrics.linear_to_lab(a), metrics.linear_to_lab(b), method="CIE 2000"))[mask]
    assert c.delta_e2000_mean == pytest.approx(exact.mean(), rel=1e-12)
    assert c.delta_e2000_median == pytest.approx(np.median(exact), rel=1e-12)
    assert c.delta_e2000_p95 == pytest.approx(np.percentile(exact, 95), rel=1e-12)
    assert c.delta_e2000_max == pytest.approx(exact.max(), rel=1e-12)
    assert c.mask_pixels == int(mask.sum())
    assert np.isnan(c.delta_e_map[0, 0]) and np.isfinite(c.delta_e_map[mask]).all()


def test_known_delta_e_pair():
    # Sharma, Wu & Dalal (2005) test data, pair 1: Lab (50, 2.6772, -79.7751) vs (50, 0, -82.7485) -> 2.0425
    assert float(colour.delta_E([50, 2.6772, -79.7751], [50, 0, -82.7485], method="CIE 2000")) == pytest.approx(2.0425, abs=1e-4)
    # identical images -> 0 everywhere, SSIM 1
    a, _ = _images(2)
    c = metrics.compare(a, a)
    assert c.delta_e2000_max == 0.0 and c.ssim == pytest.approx(1.0, abs=1e-12)


def test_ssim_agrees_with_skimage():
    a, b = _images(3, 32, 32)
    direct = structural_similarity(srgb_encode(a).astype(np.float64), srgb_encode(b).astype(np.float64),
                                   data_range=1.0, channel_axis=-1)
    assert metrics.compare(a, b).ssim == pytest.approx(direct, abs=1e-12)
    # masked: the mean of skimage's full map over the mask (all interior here)
    _, full = structural_similarity(srgb_encode(a).astype(np.float64), srgb_encode(b).astype(np.float64),
                                    data_range=1.0, channel_axis=-1, full=True)
    mask = np.zeros((32, 32), bool)
    mask[8:20, 10:25] = True
    assert metrics.compare(a, b, mask).ssim == pytest.approx(full.mean(-1)[mask].mean(), abs=1e-12)


def test_tiny_images_and_bad_input():
    a, b = _images(4, 5, 6)
    c = metrics.compare(a, b)
    assert metrics.ssim_win_size(5, 6) == 5 and np.isfinite(c.ssim)
    with pytest.raises(LookdevError, match="mask is empty"):
        metrics.compare(a, b, np.zeros((5, 6), bool))
    with pytest.raises(LookdevError, match="shapes"):
        metrics.compare(a, b[:4])
    bad = b.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(LookdevError, match="NaN"):
        metrics.compare(a, bad)


def test_heat_map_and_colour_bar():
    d = np.array([[0.0, metrics.HEAT_MAX], [np.nan, 100.0]])
    rgb = metrics.heat_map_rgb(d)
    assert rgb.shape == (2, 2, 3) and rgb.dtype == np.float32
    assert rgb[0, 0].sum() < 0.1 and rgb[0, 1].sum() > 2.0  # magma: black at 0, pale yellow at the top
    assert np.allclose(rgb[1, 0], 0.35) and np.allclose(rgb[1, 1], rgb[0, 1])  # grey outside, clipped above
    png = metrics.colour_bar_png()
    assert png[:8] == b"\x89PNG\r\n\x1a\n"

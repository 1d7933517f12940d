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


def _colour_science_lab(rgb):
    # the definitions in metrics' docstring, called in colour-science itself
    with colour.utilities.domain_range_scale("reference"):
        xyz = colour.RGB_to_XYZ(np.maximum(rgb, 0.0), colour.RGB_COLOURSPACES["ITU-R BT.709"],
                                illuminant=metrics.D65, chromatic_adaptation_transform=None)
        return colour.XYZ_to_Lab(xyz, illuminant=metrics.D65)


def test_lab_and_delta_e_match_colour_science_called_directly():
    rng = np.random.default_rng(3)
    a = rng.random((40, 50, 3)) * 1.5          # above 1 too: L* > 100
    b = np.clip(a * 1.1 + rng.normal(0, 0.05, a.shape), 0, None)
    a[0, 0], b[0, 1], a[1, 1], b[1, 1] = 0.0, 0.0, 0.5, 0.5   # black (hue 0 by rule) and equal greys
    a[2, 2] = [-0.2, 0.3, 0.1]                 # a negative channel: clamped
    lab_a, lab_b = _colour_science_lab(a), _colour_science_lab(b)
    np.testing.assert_allclose(metrics.linear_to_lab(a), lab_a, rtol=0, atol=1e-10)
    want = colour.delta_E(lab_a, lab_b, method="CIE 2000")
    np.testing.assert_allclose(metrics.delta_e2000(a, b), want, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(metrics.M_BT709_TO_XYZ, colour.RGB_COLOURSPACES["ITU-R BT.709"].matrix_RGB_to_XYZ,
                               rtol=0, atol=1e-15)


# Sharma, Wu & Dalal (2005), Table 1: Lab pairs and their CIEDE2000 (pair 14 left out, as colour-science
# does: numpy's arctan2 puts its hue difference on either side of 180 degrees depending on the platform)
SHARMA_1 = [(50, 2.6772, -79.7751), (50, 3.1571, -77.2803), (50, 2.8361, -74.0200), (50, -1.3802, -84.2814),
            (50, -1.1848, -84.8006), (50, -0.9009, -85.5211), (50, 0, 0), (50, -1, 2), (50, 2.49, -0.001),
            (50, 2.49, -0.001), (50, 2.49, -0.001), (50, 2.49, -0.001), (50, -0.001, 2.49), (50, -0.001, 2.49),
            (50, 2.5, 0), (50, 2.5, 0), (50, 2.5, 0), (50, 2.5, 0), (50, 2.5, 0), (50, 2.5, 0), (50, 2.5, 0),
            (50, 2.5, 0), (50, 2.5, 0), (60.2574, -34.0099, 36.2677), (63.0109, -31.0961, -5.8663),
            (61.2901, 3.7196, -5.3901), (35.0831, -44.1164, 3.7933), (22.7233, 20.0904, -46.6940),
            (36.4612, 47.8580, 18.3852), (90.8027, -2.0831, 1.4410), (90.9257, -0.5406, -0.9208),
            (6.7747, -0.2908, -2.4247), (2.0776, 0.0795, -1.1350)]
SHARMA_2 = [(50, 0, -82.7485), (50, 0, -82.7485), (50, 0, -82.7485), (50, 0, -82.7485), (50, 0, -82.7485),
            (50, 0, -82.7485), (50, -1, 2), (50, 0, 0), (50, -2.49, 0.0009), (50, -2.49, 0.0010),
            (50, -2.49, 0.0011), (50, -2.49, 0.0012), (50, 0.0009, -2.49), (50, 0.0011, -2.49), (50, 0, -2.5),
            (73, 25, -18), (61, -5, 29), (56, -27, -3), (58, 24, 15), (50, 3.1736, 0.5854), (50, 3.2972, 0),
            (50, 1.8634, 0.5757), (50, 3.2592, 0.3350), (60.4626, -34.1751, 39.4387), (62.8187, -29.7946, -4.0864),
            (61.4292, 2.2480, -4.9620), (35.0232, -40.0716, 1.5901), (23.0331, 14.9730, -42.5619),
            (36.2715, 50.5065, 21.2231), (91.1528, -1.6435, 0.0447), (88.6381, -0.8985, -0.7239),
            (5.8714, -0.0985, -2.2286), (0.9033, -0.0636, -0.5514)]
SHARMA_DE = [2.0425, 2.8615, 3.4412, 1.0000, 1.0000, 1.0000, 2.3669, 2.3669, 7.1792, 7.1792, 7.2195, 7.2195,
             4.8045, 4.7461, 4.3065, 27.1492, 22.8977, 31.9030, 19.4535, 1.0000, 1.0000, 1.0000, 1.0000, 1.2644,
             1.2630, 1.8731, 1.8645, 2.0373, 1.4146, 1.4441, 1.5381, 0.6377, 0.9082]


def test_sharma_2005_test_data():
    got = metrics.delta_E_CIE2000(np.array(SHARMA_1), np.array(SHARMA_2))
    np.testing.assert_allclose(got, SHARMA_DE, rtol=0, atol=1e-4)
    # symmetric in its two colours
    np.testing.assert_allclose(metrics.delta_E_CIE2000(np.array(SHARMA_2), np.array(SHARMA_1)), got, atol=1e-12)


def test_delta_e_nan_and_inf():
    import itertools

    cases = np.array(list(itertools.product([-1.0, 0.0, 1.0, -np.inf, np.inf, np.nan], repeat=3)))
    with np.errstate(all="ignore"):
        de = metrics.delta_E_CIE2000(cases, cases)
    finite = np.isfinite(cases).all(axis=1)
    assert de.shape == (len(cases),)
    np.testing.assert_array_equal(de[finite], 0.0)   # a colour against itself
    assert np.isnan(de[np.isnan(cases).any(axis=1)]).all()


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
    # the same pixels as matplotlib's own colour map lookup (the table is a copy of its data)
    from matplotlib import colormaps

    x = np.concatenate([np.linspace(0.0, metrics.HEAT_MAX, 2001), [np.nextafter(metrics.HEAT_MAX, 0), 1e9, -1.0]])
    want = colormaps["magma"](np.clip(x / metrics.HEAT_MAX, 0.0, 1.0))[..., :3].astype(np.float32)
    np.testing.assert_array_equal(metrics.heat_map_rgb(x[None]), want[None])
    svg = metrics.colour_bar_svg().decode("utf-8")
    import xml.etree.ElementTree as ET

    root = ET.fromstring(svg)   # well-formed
    texts = [t.text for t in root.iter("{http://www.w3.org/2000/svg}text")]
    assert texts == ["0", "2", "4", "6", "8", "≥10", "ΔE2000"]
    stops = list(root.iter("{http://www.w3.org/2000/svg}stop"))
    assert len(stops) == 33 and stops[0].get("offset") == "0.00000" and stops[-1].get("offset") == "1.00000"

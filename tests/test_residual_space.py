"""The fit residual's colour space (fitting.residual.lab_encode, issue 13).

Independent truth: ``tools.metrics.linear_to_lab`` and ``delta_E_CIE2000`` (themselves checked
against colour-science and Sharma, Wu & Dalal's published pairs in tests/test_metrics.py), and
finite differences for the derivatives.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from jax.test_util import check_grads

from lookdev.fitting.residual import SPACES, encode, lab_encode
from lookdev.io.errors import LookdevError
from lookdev.io.images import srgb_encode
from lookdev.tools.metrics import delta_E_CIE2000, linear_to_lab


def _colours(n=4000, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0.02, 0.9, (n, 3)).astype(np.float32)


def test_lab_encode_is_cie_lab_with_the_chroma_mapped():
    rgb = _colours()
    enc = np.asarray(lab_encode(jnp.asarray(rgb)), np.float64)
    lab = linear_to_lab(rgb)
    chroma = np.hypot(lab[:, 1], lab[:, 2])
    # lightness is L* / 100; the hue angle is Lab's; the chroma is ln(1 + 0.045 C*) / 0.045
    np.testing.assert_allclose(100 * enc[:, 0], lab[:, 0], atol=1e-4)
    dh = np.angle(np.exp(1j * (np.arctan2(enc[:, 2], enc[:, 1]) - np.arctan2(lab[:, 2], lab[:, 1]))))
    assert np.abs(dh).max() < 1e-3
    np.testing.assert_allclose(100 * np.hypot(enc[:, 1], enc[:, 2]), np.log1p(0.045 * chroma) / 0.045, atol=1e-3)
    # the white (RGB 1) is L* 100 at a* = b* = 0
    np.testing.assert_allclose(np.asarray(lab_encode(jnp.ones(3))), [1.0, 0.0, 0.0], atol=1e-6)


def test_distances_follow_ciede2000_where_delta_e_ab_does_not():
    """Small steps (2 % per channel) around 4000 colours: 100 x the Euclidean distance in the
    encoded space against CIEDE2000, by chroma band. Measured: medians 0.88, 0.99, 1.05, 1.07
    (ΔE*ab's: 1.05, 1.45, 1.90, 2.37)."""
    rng = np.random.default_rng(1)
    a = _colours()
    b = (a * (1 + rng.normal(0, 0.02, a.shape))).astype(np.float32)
    d = 100 * np.linalg.norm(np.asarray(lab_encode(jnp.asarray(a))) - np.asarray(lab_encode(jnp.asarray(b))), axis=-1)
    la, lb = linear_to_lab(a), linear_to_lab(b)
    de00 = delta_E_CIE2000(la, lb)
    de76 = np.linalg.norm(la - lb, axis=-1)
    chroma = np.hypot(la[:, 1], la[:, 2])
    for lo, hi in [(0, 10), (10, 30), (30, 60), (60, 200)]:
        band = (chroma >= lo) & (chroma < hi)
        assert band.sum() > 100
        assert 0.8 < np.median(d[band] / de00[band]) < 1.2, (lo, hi)
    saturated = chroma >= 60
    assert np.median(de76[saturated] / de00[saturated]) > 2.0   # what the chroma map corrects


def test_lab_encode_is_nan_safe_and_its_derivatives_match_finite_differences():
    odd = jnp.asarray([[0.0, 0.0, 0.0], [0.5, 0.5, 0.5], [-0.1, 0.2, 0.3], [3.0, 2.0, 1.0], [1e-6, 0.0, 0.0]], jnp.float32)
    out = lab_encode(odd)
    assert bool(jnp.all(jnp.isfinite(out)))
    jac = jax.jacfwd(lambda x: lab_encode(x).sum())(odd)
    assert bool(jnp.all(jnp.isfinite(jac)))
    for x in ([0.3, 0.1, 0.05], [0.18, 0.18, 0.18], [0.002, 0.004, 0.001], [0.05, 0.4, 0.8]):
        check_grads(lambda v: lab_encode(v) * 10.0, (jnp.asarray(x, jnp.float32),), order=1, modes=("fwd", "rev"),
                    eps=1e-3, atol=2e-2, rtol=2e-2)


def test_the_spaces():
    x = jnp.asarray(_colours(16))
    np.testing.assert_array_equal(np.asarray(encode(x, "srgb")), np.asarray(srgb_encode(x, clip=False)))
    np.testing.assert_array_equal(np.asarray(encode(x, "lab")), np.asarray(lab_encode(x)))
    assert set(SPACES) == {"lab", "srgb"}
    with pytest.raises(LookdevError, match="--residual"):
        encode(x, "log")


def test_fit_refuses_an_unknown_space_before_any_work(tmp_path):
    from pathlib import Path

    from lookdev.fitting import fit

    root = Path(__file__).resolve().parent.parent
    with pytest.raises(LookdevError, match="residual space 'log'"):
        fit(root / "references" / "potato-sphere", root / "materials" / "generic.toml", residual="log", out=tmp_path,
            progress=False)
    assert not any(tmp_path.iterdir())

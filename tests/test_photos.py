"""Real photo packets (issue #17): camera RAW through rawpy, ``lookdev packet calibrate`` on a
ColorChecker rendered by lookdev and shot through a known camera, and the fit of the calibrated
packet against the fit of the original linear photos."""
import hashlib

import numpy as np
import pytest

pytest.importorskip("rawpy")
pytest.importorskip("colour_checker_detection")

from lookdev.cli import main  # noqa: E402
from lookdev.extras.photo_synth import (CameraResponse, render_linear_packets, write_camera_packet,  # noqa: E402
                                        write_linear_dng)
from lookdev.io.images import read_image, to_lin_rec709, to_rgb  # noqa: E402
from lookdev.io.packet import load_mask, load_packet, load_photo, load_photo_and_mask  # noqa: E402
from lookdev.io.preset import load_preset  # noqa: E402

MATERIALS = __import__("pathlib").Path(__file__).resolve().parent.parent / "materials"


@pytest.fixture(scope="module")
def linear(tmp_path_factory):
    root = tmp_path_factory.mktemp("photos")
    pk, images, masks = render_linear_packets(root, load_preset(MATERIALS / "potato-raw.toml"), size=32, chart_size=128)
    return root, pk, images


def _digest(folder):
    return {p.name: hashlib.sha256(p.read_bytes()).hexdigest() for p in sorted((folder / "photos").iterdir())}


def _one_error_line(capsys, name):
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("lookdev: error:") and name in err[0], err
    return err[0]


def test_linear_dng_reads_linear_with_camera_matrix_and_clip_mask(tmp_path):
    """A LinearRaw DNG written with tifffile: LibRaw's development must be linear in the raw
    values, white-balanced by AsShotNeutral, through ColorMatrix1, with saturated pixels masked."""
    from lookdev.io.raw import read_raw
    import colour

    rng = np.random.default_rng(1)
    cam = rng.uniform(0.05, 0.6, (24, 32, 3))
    cam[3, 4] = [1.0, 0.5, 0.5]                       # one clipped red photosite
    cm = np.array([[0.9, -0.2, 0.1], [-0.3, 1.2, 0.1], [0.05, -0.1, 0.8]])   # XYZ -> camera
    neutral = np.array([0.5, 1.0, 0.8])
    write_linear_dng(tmp_path / "t.dng", cam, cm, neutral, "Test Body", black=1024, white=65000)
    rgb, clipped = read_raw(tmp_path / "t.dng")
    assert rgb.shape == (24, 32, 3) and rgb.dtype == np.float32
    assert clipped[3, 4] and clipped.sum() == 1
    # expected (dcraw's convention): white-balanced camera RGB -> rec709 by the row-normalised
    # inverse of cm @ sRGB-to-XYZ; the overall scale is LibRaw's, one number for the image
    M = cm @ colour.RGB_COLOURSPACES["sRGB"].matrix_RGB_to_XYZ
    M /= M.sum(1, keepdims=True)
    q = np.round(1024 + cam * (65000 - 1024)) / 65535.0 - 1024 / 65535.0
    want = (q / neutral) @ np.linalg.inv(M).T
    ok = ~clipped
    k = np.median(rgb[ok] / want[ok])
    np.testing.assert_allclose(rgb[ok], k * want[ok], rtol=2e-3, atol=1e-3)  # 16-bit output steps x matrix gain


def test_camera_raw_packet_masks_clipped_and_unreadable_raw_is_one_line(linear, tmp_path, capsys):
    root, pk_lin, images = linear
    dng = write_camera_packet(tmp_path / "dng", pk_lin, images, CameraResponse(gain=2.0), "dng")
    pk = load_packet(dng)
    ph = pk.photo("fit-0")
    assert ph.colorspace == "camera_raw" and (ph.height, ph.width) == (32, 32)
    img, m = load_photo(pk, ph), load_mask(pk, ph)
    # what fit / report / check call: the same two arrays from one development of the RAW file
    import lookdev.io.raw as raw_mod
    calls = []
    real = raw_mod.read_raw
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(raw_mod, "read_raw", lambda *a, **k: calls.append(1) or real(*a, **k))
        img1, m1 = load_photo_and_mask(pk, ph)
    assert len(calls) == 1 and np.array_equal(img1, img) and np.array_equal(m1, m)
    # the specular highlight of the sphere at gain 2 saturates: those pixels leave the mask
    hot = (CameraResponse(gain=2.0, noise=0.0, shot=0.0).apply(images["fit-0"]) >= 0.999).any(-1)
    hot &= (images["fit-0"] @ CameraResponse().matrix.T * 2.0 * np.array(CameraResponse().wb) > 1.05).any(-1)
    assert hot.any() and not m[hot].any() and m.sum() > 100 and np.isfinite(img).all()
    (dng / "photos" / "fit-0.dng").write_bytes(b"II*\x00 not a raw file at all" * 4)
    assert main(["packet", "calibrate", str(dng), "--chart", "chart"]) == 2
    assert "LibRaw cannot read" in _one_error_line(capsys, "fit-0.dng")


def test_camera_raw_without_the_extra_is_one_line(tmp_path, capsys, monkeypatch):
    import sys

    write_linear_dng(tmp_path / "t.dng", np.full((24, 24, 3), 0.3), np.eye(3), [1, 1, 1], "Body")
    monkeypatch.setitem(sys.modules, "rawpy", None)       # what an install without [photos] sees
    from lookdev.io.raw import raw_size
    from lookdev.io.errors import LookdevError

    with pytest.raises(LookdevError, match=r"pip install 'lookdev\[photos\]'") as e:
        raw_size(tmp_path / "t.dng")
    assert e.value.file == str(tmp_path / "t.dng")


@pytest.fixture(scope="module")
def calibrated(linear, tmp_path_factory):
    root, pk_lin, images = linear
    tiff = write_camera_packet(tmp_path_factory.mktemp("tiff") / "tiff", pk_lin, images, CameraResponse(), "tiff")
    before = _digest(tiff)
    rc = main(["packet", "calibrate", str(tiff), "--chart", "chart"])
    return tiff, rc, before


def test_calibrate_writes_table_swatch_and_keeps_photos(calibrated):
    tiff, rc, before = calibrated
    assert rc == 0
    pk = load_packet(tiff)
    c = pk.calibration
    assert c.method == "finlayson2015" and c.chart_photo == "chart" and c.camera == "Lookdev Synthetic One"
    assert c.delta_e2000_after[0] <= 1.0 < c.delta_e2000_before[0]
    assert not c.exposure_uncertain
    # the known camera's neutral gain: 0.85 * mean white balance (rows of its matrix sum to 1)
    assert c.exposure_scale == pytest.approx(1 / (0.85 * np.mean([0.62, 1.0, 0.8])), rel=0.02)
    assert (tiff / c.swatch).is_file() and (tiff / "packet.uncalibrated.toml").is_file()
    assert _digest(tiff) == before                      # the photos are never touched
    assert all(ph.calibrated for ph in pk.photos)


def test_calibrated_fit_matches_linear_fit(linear, calibrated):
    """The acceptance check: fit the original linear packet and the calibrated camera packet
    from the same start; renders of the two fitted presets agree to 0.5 ΔE00 on every photo."""
    from lookdev.fitting import fit
    from lookdev.tools.metrics import delta_e2000
    from lookdev.tools.rendering import render

    _, pk_lin, _ = linear
    tiff, rc, _ = calibrated
    assert rc == 0
    kw = dict(params="diffuse.color,scatter.amount", max_steps=15, progress=False)
    a = fit(pk_lin, MATERIALS / "generic.toml", **kw).presets["food"]
    b = fit(tiff, MATERIALS / "generic.toml", **kw).presets["food"]
    pk = load_packet(pk_lin)
    for ph in pk.photos:
        ra, rb = render(pk, ph.name, {"food": a}, quality="draft"), render(pk, ph.name, {"food": b}, quality="draft")
        m = load_mask(pk, ph)
        assert delta_e2000(ra.image, rb.image)[m].mean() <= 0.5, ph.name


def test_jpeg_with_corners_and_uncertain_exposure(linear, calibrated, tmp_path):
    """JPEG (sRGB-decoded) photos, the chart given by --corners in any order round it, and no
    [[photos.chart]] position: colour still corrected, exposure marked uncertain."""
    from lookdev.tools.calibrate import calibrate

    _, pk_lin, images = linear
    corners = calibrate(calibrated[0], "chart", write=False)["corners"]     # as detected in the TIFF
    jpg = write_camera_packet(tmp_path / "jpg", pk_lin, images, CameraResponse(), "jpeg", chart_entry=False)
    r = calibrate(jpg, "chart", corners=corners, write=False)
    assert r["calibration"].exposure_uncertain and r["delta_e_after"].mean() <= 1.5 < r["delta_e_before"].mean()
    r2 = calibrate(jpg, "chart", corners=corners[[2, 3, 0, 1]], method="cheung2004", write=False)
    np.testing.assert_allclose(r2["means"], r["means"])
    assert r2["delta_e_after"].mean() <= 1.5
    assert main(["packet", "calibrate", str(jpg), "--chart", "chart", "--corners", "1,2,3"]) == 2


def test_errors_a_photographer_understands(linear, tmp_path, capsys):
    _, pk_lin, images = linear
    tiff = write_camera_packet(tmp_path / "t", pk_lin, images, CameraResponse(), "tiff")
    assert main(["packet", "calibrate", str(tiff), "--chart", "fit-0"]) == 2          # no chart in it
    assert "no ColorChecker" in _one_error_line(capsys, "fit-0.tif")
    hot = write_camera_packet(tmp_path / "h", pk_lin, images, CameraResponse(gain=2.0), "tiff")
    assert main(["packet", "calibrate", str(hot), "--chart", "chart"]) == 2           # white patch saturated
    assert "partly clipped" in _one_error_line(capsys, "chart.tif")
    two = write_camera_packet(tmp_path / "2", pk_lin, images, CameraResponse(), "tiff",
                              cameras={"fit-1": CameraResponse(model="Other Body")})
    assert main(["packet", "calibrate", str(two), "--chart", "chart"]) == 2
    assert "one camera" in _one_error_line(capsys, "fit-1.tif")


def test_packets_without_the_new_keys_load_as_before(linear):
    _, pk_lin, _ = linear
    pk = load_packet(pk_lin)
    assert pk.calibration is None
    for ph in pk.photos:
        old = to_lin_rec709(to_rgb(read_image(ph.file)), ph.colorspace) * np.float32(2.0 ** ph.exposure)
        assert np.array_equal(load_photo(pk, ph), old.astype(np.float32))
        assert not ph.calibrated


def test_rendered_chart_obeys_the_radiometric_convention(linear, calibrated):
    """The chart lookdev rendered (original linear photo) reads reflectance * E / pi per patch,
    E by hand: distant 2.6 * cos(n, light) + dome pi * 0.08; the exposure calibrate uses."""
    from lookdev.tools.calibrate import chart_irradiance, read_patches, reference_rgb, calibrate

    _, pk_lin, _ = linear
    corners = calibrate(calibrated[0], "chart", write=False)["corners"]
    E = chart_irradiance(load_packet(calibrated[0]).photo("chart"))
    np.testing.assert_allclose(E, 2.6 / np.sqrt(1.5) + np.pi * 0.08, rtol=1e-5)
    pk = load_packet(pk_lin)
    ph = pk.photo("chart")
    means, _, _ = read_patches(load_photo(pk, ph), np.zeros((ph.height, ph.width), bool), corners, ph.file, "k")
    np.testing.assert_allclose(means, reference_rgb() * E / np.pi, rtol=0.01, atol=1e-4)


def test_calibration_table_keeps_the_users_packet_text(tmp_path):
    """calibrate writes [calibration] into packet.toml without losing the user's comments, and a
    second calibration replaces the first table instead of adding another."""
    import tomllib

    from lookdev.tools.calibrate import _write_calibration_table

    p = tmp_path / "packet.toml"
    p.write_text('# shot on set, 2026-12-01\nformat = "lookdev-packet/1"\nname = "dish"  # the hero dish\n\n'
                 '[[photos]]\nname = "a"\n\n[calibration]\nmethod = "old"\n\n[[objects]]\nname = "o"\n')
    for method in ("cheung2004", "finlayson2015"):
        data = tomllib.loads(p.read_text())
        data["calibration"] = {"method": method, "matrix": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]}
        _write_calibration_table(p, data)
        text = p.read_text()
        assert "# shot on set, 2026-12-01" in text and "# the hero dish" in text
        assert text.count("[calibration]") == 1 and tomllib.loads(text) == data

"""``lookdev packet calibrate PACKET --chart PHOTO``: colour-calibrate a packet from a ColorChecker
Classic (24 patches) in one of its photos (issue #17).

1. Find the chart: ``colour-checker-detection`` (segmentation) or four corner pixels
   (``--corners`` / the photo's ``[[photos.chart]] corners``). The patch order is settled by
   trying the 8 ways round the quadrilateral and keeping the one a 3 x 3 fit explains best.
2. Patch means: the central 40 % of each of the 6 x 4 cells (a homography from the corners).
   A patch with a clipped pixel (``packet.decode_photo``) is an error: the chart is clipped.
3. Exposure: the chart's reflectance ``rho`` (colour-science's ColorChecker24 After November
   2014, xyY under D50, Bradford-adapted to D65 linear Rec.709) under the irradiance E that the
   photo's lights give at ``[[photos.chart]] position / normal`` (``geometry.lights.
   unshadowed_irradiance``; the chart must be unshadowed) reads ``rho * E / pi`` (the packet
   convention). The gain that puts the neutral patches 19-23 there is ``exposure_scale``;
   without a chart position, E = pi (the chart reads its reflectance) and the photos are marked
   ``exposure_uncertain``.
4. ``colour.characterisation.matrix_colour_correction`` fits the transform (Finlayson 2015
   root-polynomial by default; Cheung 2004; Vandermonde), ΔE00 of the patches before (the
   exposure only) and after, the before/after swatch PNG, and the ``[calibration]`` table in
   packet.toml (the previous packet.toml kept once as packet.uncalibrated.toml; photos are
   never touched).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ..io.calibration import DEFAULT_ORDER, METHODS, Calibration, apply_calibration
from ..io.errors import LookdevError

CHART = "ColorChecker24 - After November 2014"
NEUTRALS = slice(18, 23)    # white .. neutral 3.5 (the black patch is mostly noise)
SAMPLE = 0.4                # share of a cell's side sampled, centred (the patch is ~80 % of it)
SWATCH = "calibration/chart-swatch.png"


def reference_rgb() -> np.ndarray:
    """(24, 3) float64 linear Rec.709 (D65) reflectance of the ColorChecker Classic patches, in
    reading order (dark skin .. black)."""
    import colour

    cc = colour.CCS_COLOURCHECKERS[CHART]
    xyz = colour.xyY_to_XYZ(np.array(list(cc.data.values())))
    return np.asarray(colour.XYZ_to_RGB(xyz, colour.RGB_COLOURSPACES["ITU-R BT.709"], illuminant=cc.illuminant,
                                        chromatic_adaptation_transform="Bradford"), np.float64)


def patch_names() -> list[str]:
    import colour

    return list(colour.CCS_COLOURCHECKERS[CHART].data)


def _homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """3 x 3 H with dst ~ H src (4 point pairs, DLT)."""
    A = []
    for (x, y), (u, v) in zip(src, dst):
        A.append([x, y, 1, 0, 0, 0, -u * x, -u * y, -u])
        A.append([0, 0, 0, x, y, 1, -v * x, -v * y, -v])
    return np.linalg.svd(np.asarray(A, np.float64))[2][-1].reshape(3, 3)


def sample_points(corners: np.ndarray, n: int = 7) -> np.ndarray:
    """(24, n*n, 2) pixel positions [x, y] in the central SAMPLE of each cell; ``corners`` (4, 2)
    are the grid's corners in the order dark skin, bluish green, black, white."""
    H = _homography(np.array([[0, 0], [6, 0], [6, 4], [0, 4]], np.float64), np.asarray(corners, np.float64))
    s = (np.arange(n) + 0.5) / n * SAMPLE + (1 - SAMPLE) / 2
    out = []
    for r in range(4):
        for c in range(6):
            X, Y = np.meshgrid(c + s, r + s)
            p = np.stack([X.ravel(), Y.ravel(), np.ones(X.size)], -1) @ H.T
            out.append(p[:, :2] / p[:, 2:])
    return np.asarray(out)


def _orderings(corners: np.ndarray):
    c = np.asarray(corners, np.float64)
    for rev in (False, True):
        q = c[::-1] if rev else c
        for k in range(4):
            yield np.roll(q, -k, axis=0)


def read_patches(rgb: np.ndarray, clipped: np.ndarray, corners, file, key) -> tuple[np.ndarray, np.ndarray, list]:
    """Patch means (24, 3) of a decoded linear photo, the corners in reading order (4, 2), and
    per patch whether a sample is clipped. The orientation: of the 8 orderings of the corners,
    the one whose patch means a least-squares 3 x 3 maps best onto the reference (relative)."""
    h, w = rgb.shape[:2]
    corners = np.asarray(corners, np.float64)
    if np.any(corners < -0.5) or np.any(corners[:, 0] > w - 0.5) or np.any(corners[:, 1] > h - 0.5):
        raise LookdevError("the colour chart is partly outside the frame; the whole chart must be in the photo",
                           file=file, key=key)
    ref = reference_rgb()
    best = None
    for order in _orderings(corners):
        pts = sample_points(order)
        # pixel (i, j) covers [j, j+1) x [i, i+1): the one under each sample point
        xi = np.clip(np.floor(pts[..., 0]).astype(int), 0, w - 1)
        yi = np.clip(np.floor(pts[..., 1]).astype(int), 0, h - 1)
        means = rgb[yi, xi].mean(axis=1)
        M, res, *_ = np.linalg.lstsq(means, ref, rcond=None)
        err = float(np.sum((means @ M - ref) ** 2))
        if best is None or err < best[0]:
            best = (err, means, order, clipped[yi, xi].any(axis=1))
    err, means, order, clip = best
    # a ColorChecker explains itself to a few per cent; anything else (a wrong quadrilateral) does not
    if err > 0.05 * float(np.sum(ref ** 2)) or not np.all(np.isfinite(means)):
        raise LookdevError("no ColorChecker Classic found: the patches at the chart corners do not match the chart",
                           file=file, key=key)
    return means.astype(np.float64), order, list(np.flatnonzero(clip))


def detect_corners(rgb: np.ndarray, file, key) -> np.ndarray:
    """(4, 2) pixel corners [x, y] of a ColorChecker Classic found by colour-checker-detection's
    segmentation in the sRGB-encoded image (it segments display-referred images)."""
    try:
        import colour_checker_detection as ccd
    except ImportError:
        raise LookdevError("finding the chart needs colour-checker-detection: pip install 'lookdev[photos]' "
                           "(or give --corners)", file=file, key=key) from None
    from ..io.images import srgb_encode

    h, w = rgb.shape[:2]
    found = ()
    # the segmentation thresholds display values: try the photo as it is, then brighter / darker
    for norm in (1.0, float(np.percentile(rgb, 99.5)), 2.0 * float(np.percentile(rgb, 99.5)), float(rgb.max())):
        img = srgb_encode(rgb / max(norm, 1e-6))
        try:
            found = ccd.detect_colour_checkers_segmentation(img, additional_data=True)
        except Exception:  # OpenCV errors on degenerate images mean the same: nothing found
            found = ()
        if found:
            break
    if not found:
        raise LookdevError("no ColorChecker Classic found in the photo (is the whole chart in frame and lit? "
                           "or give its corners with --corners)", file=file, key=key)
    quad = np.asarray(found[0].quadrilateral, np.float64).reshape(4, 2)
    # the detector works at a fixed working size (SETTINGS_SEGMENTATION_COLORCHECKER_CLASSIC):
    # its quadrilateral is in that image's pixels; scale back to ours
    s = ccd.SETTINGS_SEGMENTATION_COLORCHECKER_CLASSIC
    ww = s["working_width"]
    scale = w / ww
    return quad * scale


def chart_irradiance(photo) -> np.ndarray | None:
    """(3,) irradiance of the photo's lights at its first ``[[photos.chart]]`` (None if none)."""
    from ..geometry.lights import unshadowed_irradiance

    if not photo.charts:
        return None
    ch = photo.charts[0]
    p, n = np.asarray(ch.position)[None], np.asarray(ch.normal)[None]
    return np.sum([unshadowed_irradiance(L, p, n)[0] for L in photo.lights], axis=0).astype(np.float64)


def delta_e_patches(reference: np.ndarray, measured: np.ndarray) -> np.ndarray:
    """(24,) CIEDE2000 between (24, 3) linear Rec.709 patch colours (reflectance units)."""
    from .metrics import delta_e2000

    return delta_e2000(reference[None], measured[None])[0]


def swatch_image(ref: np.ndarray, before: np.ndarray, after: np.ndarray, cell: int = 48) -> np.ndarray:
    """(4*cell, 6*cell, 3) linear image: each patch a cell, left half the photo before calibration
    (exposure only), right half after, a centre square the reference."""
    img = np.zeros((4 * cell, 6 * cell, 3), np.float32)
    q = cell // 4
    for i in range(24):
        r, c = divmod(i, 6)
        y, x = r * cell, c * cell
        img[y + 2:y + cell - 2, x + 2:x + cell // 2] = before[i]
        img[y + 2:y + cell - 2, x + cell // 2:x + cell - 2] = after[i]
        img[y + cell // 2 - q // 2:y + cell // 2 + q // 2, x + cell // 2 - q // 2:x + cell // 2 + q // 2] = ref[i]
    return img


def fit_calibration(means: np.ndarray, target: np.ndarray, method: str, order: int | None = None):
    """The exposure gain (neutral patches, green channel ratio of sums) and the colour transform
    from patch means (24, 3) to target (24, 3). Returns (exposure_scale, matrix)."""
    import colour.characterisation as cc

    order = DEFAULT_ORDER[method][1] if order is None else order
    scale = float(np.sum(target[NEUTRALS]) / max(np.sum(means[NEUTRALS]), 1e-12))
    M = cc.matrix_colour_correction(np.maximum(means, 0.0) * scale, target, method=METHODS[method],
                                    **{DEFAULT_ORDER[method][0]: order})
    return scale, np.asarray(M, np.float64), order


def calibrate(packet_dir: str | Path, chart: str, method: str = "finlayson2015", corners=None,
              swatch: str | Path | None = None, write: bool = True) -> dict:
    """Calibrate the packet from the chart in photo ``chart``; write ``[calibration]`` into
    packet.toml and the swatch PNG (when ``write``). Returns a dict: calibration (Calibration),
    delta_e_before / delta_e_after (24,), means (24, 3), target (24, 3), corners (4, 2), swatch."""
    from ..io.images import write_png
    from ..io.packet import decode_photo, load_packet, one_camera
    from ..io.validate import read_toml

    if method not in METHODS:
        raise LookdevError(f"unknown method {method!r}; one of {', '.join(METHODS)}", key="--method")
    pk = load_packet(packet_dir)
    ph = pk.photo(chart)
    key = f"{ph.key}.file"
    camera = one_camera(pk.photos, pk.file) or ""
    rgb, clipped = decode_photo(ph)
    if corners is None and ph.charts and ph.charts[0].corners is not None:
        corners = ph.charts[0].corners
    quad = detect_corners(rgb, ph.file, key) if corners is None else np.asarray(corners, np.float64).reshape(4, 2)
    means, order, clipped_patches = read_patches(rgb, clipped, quad, ph.file, key)
    names = patch_names()
    if clipped_patches:
        raise LookdevError(f"the colour chart is partly clipped (patch {', '.join(names[i] for i in clipped_patches)} "
                           f"saturated): shoot it one stop darker", file=ph.file, key=key)
    ref = reference_rgb()
    E = chart_irradiance(ph)
    uncertain = E is None
    e_over_pi = np.full(3, 1.0) if uncertain else E / np.pi
    if not uncertain and np.min(e_over_pi) <= 1e-9:
        raise LookdevError("the packet's lights give no light at the chart's position and normal",
                           file=pk.file, key=f"{ph.key}.chart[0]")
    target = ref * e_over_pi
    scale, M, order_n = fit_calibration(means, target, method)
    cal = Calibration(method=method, order=order_n, matrix=tuple(map(tuple, M)), exposure_scale=scale,
                      exposure_uncertain=uncertain, chart_photo=ph.name, camera=camera)
    before = means * scale
    after = apply_calibration(means, cal).astype(np.float64)
    de_b = delta_e_patches(ref, before / e_over_pi)
    de_a = delta_e_patches(ref, after / e_over_pi)
    swatch_rel = str(swatch) if swatch is not None else SWATCH
    from dataclasses import replace

    cal = replace(cal, delta_e2000_before=(float(de_b.mean()), float(de_b.max())),
                  delta_e2000_after=(float(de_a.mean()), float(de_a.max())), swatch=swatch_rel)
    swatch_path = pk.root / swatch_rel
    if write:
        write_png(swatch_path, swatch_image(ref, before / e_over_pi, after / e_over_pi))
        data = read_toml(pk.file, "packet.toml")
        backup = pk.root / "packet.uncalibrated.toml"
        if "calibration" not in data and not backup.exists():
            from ..io.atomic import atomic_write_bytes

            atomic_write_bytes(backup, pk.file.read_bytes())
        data["calibration"] = cal.as_table()
        _write_calibration_table(pk.file, data)
    return {"calibration": cal, "delta_e_before": de_b, "delta_e_after": de_a, "means": means, "target": target,
            "corners": order, "swatch": swatch_path, "irradiance": E, "names": names}


def _write_calibration_table(path, data: dict) -> None:
    """Write ``data["calibration"]`` into packet.toml keeping the user's text (comments, order):
    an old ``[calibration]`` table is cut out and the new one appended, atomically. The text is
    parsed back and must equal ``data``; only if it does not is the whole file re-serialised."""
    import re
    import tomllib

    import tomli_w

    from ..io.atomic import atomic_write_text
    from ..io.packet import write_packet_toml

    text = path.read_text()
    lines = text.splitlines(keepends=True)
    out, skip = [], False
    for ln in lines:
        head = re.match(r"\s*\[\[?\s*([A-Za-z0-9_.\-\"' ]+?)\s*\]\]?", ln)
        if head:
            name = head.group(1).strip().strip("\"'")
            skip = name == "calibration" or name.startswith("calibration.")
        if not skip:
            out.append(ln)
    body = "".join(out).rstrip("\n") + "\n\n" + tomli_w.dumps({"calibration": data["calibration"]})
    try:
        same = tomllib.loads(body) == tomllib.loads(tomli_w.dumps(data))
    except tomllib.TOMLDecodeError:
        same = False
    if same:
        atomic_write_text(path, body)
    else:
        write_packet_toml(path, data)


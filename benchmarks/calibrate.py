"""Issue #17 end to end at a larger size than the test: render the synthetic ColorChecker packet
with lookdev, shoot it through the known camera (16-bit TIFF and JPEG), calibrate with each
method, then fit the calibrated TIFF packet and the original linear packet from the same start
and compare renders of the two fitted presets on every photo (ΔE00 over the mask).

    python benchmarks/calibrate.py [--size 48] [--chart-size 160] [--max-steps 20] [--out out/bench-calibrate]

Prints one table of chart ΔE00 per method and format, and one of the fit agreement per photo.
"""
from __future__ import annotations

import argparse
import shutil
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--size", type=int, default=48)
    ap.add_argument("--chart-size", type=int, default=160)
    ap.add_argument("--max-steps", type=int, default=20)
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "bench-calibrate")
    ap.add_argument("--swatch", type=Path, help="also copy the TIFF packet's Finlayson swatch here")
    a = ap.parse_args()

    from lookdev.extras.photo_synth import CameraResponse, render_linear_packets, write_camera_packet
    from lookdev.fitting import fit
    from lookdev.io.packet import load_mask, load_packet
    from lookdev.io.preset import load_preset
    from lookdev.tools.calibrate import calibrate
    from lookdev.tools.metrics import delta_e2000
    from lookdev.tools.rendering import render

    t0 = time.perf_counter()
    if a.out.exists():
        shutil.rmtree(a.out)
    lin, images, _ = render_linear_packets(a.out, load_preset(ROOT / "materials" / "potato-raw.toml"),
                                           size=a.size, chart_size=a.chart_size)
    print(f"rendered the packet ({a.size}^2 photos, {a.chart_size}^2 chart photo) in {time.perf_counter() - t0:.0f} s")
    cam = CameraResponse()
    packets = {fmt: write_camera_packet(a.out / fmt, lin, images, cam, fmt) for fmt in ("tiff", "jpeg")}
    print("\n| photos | method | patch ΔE00 before mean / max | after mean / max | exposure scale |")
    print("| --- | --- | --- | --- | --- |")
    for fmt, pk in packets.items():
        for method in ("finlayson2015", "cheung2004", "vandermonde"):
            r = calibrate(pk, "chart", method=method, write=False)
            b, af = r["delta_e_before"], r["delta_e_after"]
            print(f"| {fmt} | {method} | {b.mean():.2f} / {b.max():.2f} | {af.mean():.2f} / {af.max():.2f} | "
                  f"{r['calibration'].exposure_scale:.4f} |")
    r = calibrate(packets["tiff"], "chart", method="finlayson2015")     # written: the fit applies it
    if a.swatch:
        shutil.copy(r["swatch"], a.swatch)
    kw = dict(max_steps=a.max_steps, progress=False)
    t1 = time.perf_counter()
    fa = fit(lin, ROOT / "materials" / "generic.toml", **kw)
    fb = fit(packets["tiff"], ROOT / "materials" / "generic.toml", **kw)
    print(f"\nfits (default parameters, --max-steps {a.max_steps}): {time.perf_counter() - t1:.0f} s; "
          f"steps {fa.steps} (linear) / {fb.steps} (calibrated TIFF)")
    pk = load_packet(lin)
    print("\n| photo | role | ΔE00 mean, calibrated-fit vs linear-fit render | p95 |")
    print("| --- | --- | --- | --- |")
    for ph in pk.photos:
        ra = render(pk, ph.name, {"food": fa.presets["food"]}).image
        rb = render(pk, ph.name, {"food": fb.presets["food"]}).image
        d = delta_e2000(ra, rb)[load_mask(pk, ph)]
        print(f"| {ph.name} | {ph.role} | {d.mean():.3f} | {np.percentile(d, 95):.3f} |")
    print(f"\ntotal {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()

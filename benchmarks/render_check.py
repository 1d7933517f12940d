"""Before/after check of final-quality renders: does a speed change keep the pictures?

Usage (run once with the old code, once with the new, then compare):
    .venv/bin/python benchmarks/render_check.py save OUT.npz [--big PACKET]
    .venv/bin/python benchmarks/render_check.py compare BEFORE.npz AFTER.npz

Cases (``final`` quality, the photo's own size unless noted): opaque-validation's four photos
with the matte / board presets and the glossy slot as matte (direct light, shadows between the
objects, a block with creases); potato-sphere's four photos with the potato preset less its
card reflection and specular (softening, three scatter lobes' first, Gummi); and, with --big,
the 1.3M-triangle sphere of benchmarks/whole.py at 1024^2. ``compare`` prints per image the
max |difference| relative to the image's max, CIEDE2000 (mean / p99 / max over covered
pixels) and the coverage difference.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _cases(big: Path | None):
    from lookdev.io.preset import load_preset, preset_from_dict, to_dict

    slots = ROOT / "materials" / "reference-slots"
    matte = load_preset(slots / "matte.toml")
    board = load_preset(slots / "board.toml")
    pot = dict(to_dict(load_preset(slots / "potato.toml")))
    pot.pop("reflection", None), pot.pop("specular", None), pot.pop("coat", None)
    potato = preset_from_dict(pot)
    yield "opaque-validation", ROOT / "references" / "opaque-validation", {"matte": matte, "glossy": matte, "board": board}
    yield "potato-sphere", ROOT / "references" / "potato-sphere", {"potato": potato}
    if big is not None:
        yield "big-sphere", big, {"food": load_preset(big / "presets" / "food.toml")}


def save(out: Path, big: Path | None) -> None:
    from lookdev.io.packet import load_packet
    from lookdev.tools.rendering import RenderCache, render

    arrays = {}
    for name, folder, presets in _cases(big):
        pk = load_packet(folder)
        cache = RenderCache()
        for ph in pk.photos:
            r = render(pk, ph.name, presets, quality="final", cache=cache)
            arrays[f"{name}/{ph.name}/image"] = r.image
            arrays[f"{name}/{ph.name}/coverage"] = r.coverage
            print(f"{name}/{ph.name}: {r.seconds:.1f} s", flush=True)
    np.savez_compressed(out, **arrays)


def compare(a: Path, b: Path) -> int:
    from lookdev.tools.metrics import delta_e2000

    A, B = np.load(a), np.load(b)
    print("| image | max abs diff / image max | ΔE00 mean | p99 | max | coverage max diff |")
    print("|---|---|---|---|---|---|")
    for k in sorted(A.files):
        if not k.endswith("/image"):
            continue
        x, y = A[k], B[k]
        c = k[:-len("image")] + "coverage"
        cov = A[c] > 0
        de = delta_e2000(np.clip(x, 0, None), np.clip(y, 0, None))[cov]
        print(f"| {k[:-6]} | {np.abs(x - y).max() / max(float(x.max()), 1e-12):.2e} | {de.mean():.4f} | "
              f"{np.percentile(de, 99):.3f} | {de.max():.3f} | {np.abs(A[c] - B[c]).max():.1e} |")
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("save")
    s.add_argument("out", type=Path)
    s.add_argument("--big", type=Path, default=None, help="the big-sphere packet folder (benchmarks/whole.py writes one)")
    c = sub.add_parser("compare")
    c.add_argument("before", type=Path)
    c.add_argument("after", type=Path)
    a = ap.parse_args(argv)
    if a.cmd == "save":
        save(a.out, a.big)
        return 0
    return compare(a.before, a.after)


if __name__ == "__main__":
    sys.exit(main())

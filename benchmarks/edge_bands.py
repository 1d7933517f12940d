"""Where a default fit's error sits: the silhouette band of the mask against the inside.

    python benchmarks/edge_bands.py PACKET [--preset materials/generic.toml] [--resolution 1.0]
                                    [--params KEYS] [--fit-edges] [--out DIR]

Fits PACKET like ``benchmarks/fit.py`` (same start, same binding, same defaults) in this
process, then splits each photo's mean CIEDE2000 over the photo mask (what fit.py scores) into
the outer 1, 2, 3 and 4 px of the mask and the rest (the mask eroded by 4 px, 3x3 element),
with the mean ΔL*, Δa*, Δb* (render minus photo) in each, and counts the scored pixels the
residual never sees (photo mask >= 0.5 but not "inside the mask and fully covered", the
residual's rule, ``fitter.build_levels``). ``--fit-edges`` fits those pixels too (the residual
already compares the render composited over the photo's background, so partly covered pixels
compare like with like): the residual pixels become the whole metric mask. Prints one JSON
line per photo (``BAND {...}``) and the fit's rows.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def bands(ref, img, mask, widths=(1, 2, 3, 4)) -> dict:
    """ref, img (H,W,3) linear Rec.709; mask (H,W) bool -> {band: {n, de, dL, da, db}}: band "k px"
    is the mask minus its erosion by k px (3x3 element), "inside" the mask eroded by max(widths)."""
    from scipy.ndimage import binary_erosion

    from lookdev.tools.metrics import delta_e2000, linear_to_lab

    de = delta_e2000(ref, img)
    dlab = linear_to_lab(img) - linear_to_lab(ref)
    out = {}

    def stat(sel):
        if not sel.any():
            return {"n": 0}
        d = dlab[sel]
        return {"n": int(sel.sum()), "de": float(de[sel].mean()), "dL": float(d[:, 0].mean()),
                "da": float(d[:, 1].mean()), "db": float(d[:, 2].mean())}

    st = np.ones((3, 3), bool)
    for k in widths:
        out[f"{k}px"] = stat(mask & ~binary_erosion(mask, st, iterations=k))
    out["inside"] = stat(binary_erosion(mask, st, iterations=max(widths)))
    out["all"] = stat(mask)
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("packet")
    ap.add_argument("--preset", default=str(ROOT / "materials" / "generic.toml"))
    ap.add_argument("--resolution", type=float, default=1.0)
    ap.add_argument("--max-steps", type=int, default=40)
    ap.add_argument("--params", default=None)
    ap.add_argument("--fit-edges", action="store_true", help="residual pixels = the whole metric mask")
    ap.add_argument("--out", default=None)
    ap.add_argument("--depth-tint", choices=("auto", "on", "off"), default="auto",
                    help="the default [depth_tint] (fit's depth_tint=None / True / False)")
    ap.add_argument("--reach", type=float, default=None, help="unknowns.DEPTH_REACH for this run")
    ap.add_argument("--lobes", type=int, choices=(1, 2, 3), default=None)
    a = ap.parse_args()
    sys.path.insert(0, str(ROOT))
    sys.path.insert(0, str(ROOT / "benchmarks"))
    from fit import _params

    from lookdev.fitting import fitter
    from references import board_binds

    seen = {}
    build = fitter.build_levels

    def build_levels(*args, **kw):   # record the levels (masks, coverage); --fit-edges widens the residual
        levels = build(*args, **kw)
        for pl in levels:
            seen[pl.photo.name] = pl
            if a.fit_edges:
                pl.mask_fit = pl.mask_metric.copy()
        return levels

    fitter.build_levels = build_levels
    if a.reach is not None:
        from lookdev.fitting import unknowns

        unknowns.DEPTH_REACH = a.reach
    res = fitter.fit(a.packet, a.preset, bind=board_binds(a.packet), params=_params(a.params), max_steps=a.max_steps,
                     resolution=a.resolution, out=a.out, progress=False, lobes=a.lobes,
                     depth_tint={"auto": None, "on": True, "off": False}[a.depth_tint])
    for row in res.photos:
        pl = seen[row["name"]]
        im = res.images[row["name"]]
        b = bands(im["reference"], im["after"], pl.mask_metric)
        from lookdev.shading import coverage

        cov = np.asarray(coverage(pl.static))
        m = pl.mask_metric
        fitted = m & (cov >= fitter.COVERED)   # the residual's pixels of a fit photo, as in build_levels
        from lookdev.tools.metrics import delta_e2000

        de = delta_e2000(im["reference"], im["after"])
        never = m & ~pl.mask_fit if row["role"] == "fit" else m & ~fitted
        b["never_fitted"] = {"n": int(never.sum()), "of": int(m.sum()),
                             "de": float(de[never].mean()) if never.any() else None}
        print("BAND " + json.dumps({"photo": row["name"], "role": row["role"],
                                    "de": row["delta_e2000_mean_after"], "bands": b}), flush=True)
    fitp = [p["delta_e2000_mean_after"] for p in res.photos if p["role"] == "fit"]
    hold = [p["delta_e2000_mean_after"] for p in res.photos if p["role"] == "holdout"]
    print("ROW " + json.dumps({"packet": Path(a.packet).name, "fit_after": float(np.mean(fitp)),
                               "hold_after": float(np.mean(hold)) if hold else None, "seconds": res.seconds,
                               "steps": res.steps, "extensions": res.report.get("extensions"), "photos": {p["name"]: p["delta_e2000_mean_after"] for p in res.photos},
                               "params": res.params}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())

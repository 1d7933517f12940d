"""Benchmark ``lookdev fit`` on the reference packets (references/<name>/packet.toml).

    python benchmarks/fit.py [PACKET ...] [--preset materials/generic.toml] [--max-steps 40]
                             [--resolution 1.0] [--out /tmp/lookdev-fit-bench] [--params KEYS]
                             [--stop-rtol 1e-3] [--stop-window 5] [--json ROWS.json]
                             [--depth-reach bounded|free|auto] [--residual srgb|lab]
                             [--residual-ss 1|2|3|quality] [--prior X]

Each packet is fitted in its own subprocess (so peak memory is per packet, ru_maxrss) from
ONE generic start preset for every food slot (a non-food slot, the board in truth.json, is
bound to materials/reference-slots/board.toml: it is outside every mask and not fitted, the
binding only makes the pictures show a grey board); prints a table: steps, seconds per step,
total seconds (compile and static work included), peak RSS, mean CIEDE2000 on fit / holdout
photos before -> after, and the worst fit and holdout photo. ``--params`` is ``lookdev fit``'s
(comma list of keys or sections); a leading ``+`` adds them to the default set, e.g.
``--params +depth_tint`` fits the default keys and the ``[depth_tint]`` keys.
``--stop-rtol`` is ``lookdev fit``'s (0: every step); ``--stop-window`` replaces solve.STOP_WINDOW
in the packet's subprocess (a benchmark knob only), ``--prior`` replaces residual.PRIOR there (the weak
pull toward the start, in z; a benchmark knob only). After the table, one ``losses`` line per
packet: the best loss after each step and the level of each step (res.losses / res.levels), so
a run's history is kept with its table; ``--json`` also writes every row, histories included.
"""
from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def _params(spec: str | None):
    """``--params`` as fit() takes it: None (the default set), or keys; ``+KEYS`` = defaults + KEYS."""
    if not spec or not spec.startswith("+"):
        return spec or None
    from lookdev.fitting.unknowns import DEFAULT_KEYS, select_params

    return tuple(dict.fromkeys(DEFAULT_KEYS + select_params(spec[1:])))


def _one(packet: str, preset: str, max_steps: int, resolution: float, out: str, params: str | None = None,
         lobes=None, bounce=None, depth_tint=None, stop_rtol=None, stop_window=None, depth_reach="bounded",
         residual="srgb", residual_ss="1", prior=None) -> None:
    import resource

    sys.path.insert(0, str(ROOT))
    from lookdev.fitting import fitter, residual as residual_mod, solve
    from lookdev.fitting.fitter import fit

    if stop_window is not None:   # read at each solver's construction; fitter's copy goes into fit.json
        solve.STOP_WINDOW = fitter.STOP_WINDOW = int(stop_window)
    if prior is not None:   # read when the step is traced (the exported data residual holds no prior)
        residual_mod.PRIOR = float(prior)
    stop = {} if stop_rtol is None else {"stop_rtol": float(stop_rtol)}

    from references import board_binds

    res = fit(packet, preset, bind=board_binds(packet), params=_params(params), max_steps=max_steps, resolution=resolution, out=out,
              progress=False, lobes=lobes, bounce=bounce, depth_tint=depth_tint, depth_reach=depth_reach,
              residual=residual, residual_ss=None if residual_ss == "quality" else int(residual_ss), **stop)
    new = ("scatter2.", "scatter3.", "bounce.", "depth_tint.")   # the issue-13 extensions' keys, with standard errors
    fitp = [p for p in res.photos if p["role"] == "fit"]
    hold = [p for p in res.photos if p["role"] == "holdout"]
    mean = lambda rows, k: sum(r[k] for r in rows) / len(rows) if rows else float("nan")  # noqa: E731
    row = {"packet": Path(packet).name, "steps": res.steps, "seconds": res.seconds,
           "solve_seconds": sum(v for k, v in res.report["timings"].items() if k.startswith("solve")),
           "result": res.result, "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
           "fit_before": mean(fitp, "delta_e2000_mean_before"), "fit_after": mean(fitp, "delta_e2000_mean_after"),
           "hold_before": mean(hold, "delta_e2000_mean_before"), "hold_after": mean(hold, "delta_e2000_mean_after"),
           "timings": res.report["timings"], "unconstrained": res.unconstrained,
           "photos": {p["name"]: [p["role"], p["delta_e2000_mean_after"]] for p in res.photos},
           "extensions": res.report.get("extensions"), "stopping": res.report.get("stopping"),
           "losses": [float(x) for x in res.losses], "levels": [int(x) for x in res.levels],
           "new_keys": {s: {k: [v, res.stderr[s].get(k)] for k, v in d.items() if k.startswith(new)}
                        for s, d in res.params.items()}}
    print("ROW " + json.dumps(row), flush=True)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("packets", nargs="*")
    ap.add_argument("--preset", default=str(ROOT / "materials" / "generic.toml"))
    ap.add_argument("--max-steps", type=int, default=40)
    ap.add_argument("--resolution", type=float, default=1.0)
    ap.add_argument("--out", default="/tmp/lookdev-fit-bench")
    ap.add_argument("--params", default=None, help="keys to fit (lookdev fit --params); +KEYS adds to the seed's "
                    "default keys (then one lobe unless --lobes says more)")
    ap.add_argument("--lobes", type=int, choices=(1, 2, 3), help="scatter lobes (default: lookdev fit's rule)")
    ap.add_argument("--bounce", choices=("auto", "on", "off"), default="auto", help="fit bounce.amount (default auto)")
    ap.add_argument("--depth-tint", choices=("auto", "on", "off"), default="auto",
                    help="fit the bounded view-depth tint (default auto: lookdev fit's rule)")
    ap.add_argument("--depth-reach", choices=("bounded", "free", "auto"), default="bounded",
                    help="lookdev fit --depth-reach: the fitted tint's reach (default bounded)")
    ap.add_argument("--residual", choices=("srgb", "lab"), default="srgb",
                    help="lookdev fit --residual: the residual's colour space (default srgb)")
    ap.add_argument("--stop-rtol", type=float, default=None,
                    help="lookdev fit --stop-rtol (default: solve.STOP_RTOL; 0 runs every step)")
    ap.add_argument("--stop-window", type=int, default=None, help="steps in the early stop's window "
                    "(default: solve.STOP_WINDOW)")
    ap.add_argument("--json", default=None, help="also write the rows (loss histories included) to this file")
    ap.add_argument("--residual-ss", choices=("1", "2", "3", "quality"), default="1",
                    help="lookdev fit --residual-ss: the residual's supersamples per axis (default 1)")
    ap.add_argument("--prior", type=float, default=None, help="the weak prior's weight in z (default "
                    "residual.PRIOR, 3e-3; a benchmark knob only)")
    ap.add_argument("--one", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        _one(a.one, a.preset, a.max_steps, a.resolution, a.out, a.params, a.lobes,
             {"auto": None, "on": True, "off": False}[a.bounce], {"auto": None, "on": True, "off": False}[a.depth_tint],
             a.stop_rtol, a.stop_window, a.depth_reach, a.residual, a.residual_ss, a.prior)
        return 0
    packets = a.packets or sorted(str(p.parent) for p in (ROOT / "references").glob("*/packet.toml"))
    rows = []
    env = dict(os.environ, JAX_PLATFORMS=os.environ.get("JAX_PLATFORMS", "cpu"))
    for pk in packets:
        out = str(Path(a.out) / Path(pk).name)
        cmd = [sys.executable, __file__, "--one", pk, "--preset", a.preset, "--max-steps", str(a.max_steps),
               "--resolution", str(a.resolution), "--out", out, "--bounce", a.bounce, "--depth-tint", a.depth_tint,
               "--depth-reach", a.depth_reach, "--residual", a.residual, "--residual-ss", a.residual_ss] + \
            (["--lobes", str(a.lobes)] if a.lobes else []) + (["--params", a.params] if a.params else []) + \
            (["--stop-rtol", repr(a.stop_rtol)] if a.stop_rtol is not None else []) + \
            (["--stop-window", str(a.stop_window)] if a.stop_window is not None else []) + \
            (["--prior", repr(a.prior)] if a.prior is not None else [])
        p = subprocess.run(cmd, capture_output=True, text=True, env=env)
        line = [x for x in p.stdout.splitlines() if x.startswith("ROW ")]
        if p.returncode != 0 or not line:
            print(f"{Path(pk).name}: failed\n{p.stderr[-2000:]}", file=sys.stderr)
            continue
        r = json.loads(line[-1][4:])
        rows.append(r)
        print(f"{r['packet']}: {r['steps']} steps, {r['seconds']:.1f} s, fit dE {r['fit_after']:.2f}, "
              f"holdout dE {r['hold_after']:.2f}", file=sys.stderr, flush=True)
    hdr = f"{'packet':<20} {'steps':>5} {'s/step':>7} {'total s':>8} {'peak MB':>8} {'result':<18} " \
          f"{'fit dE before->after':>21} {'holdout dE before->after':>25} {'worst fit':>9} {'worst holdout':>13}"
    print(hdr)
    print("-" * len(hdr))
    def worst(r, role):
        return max((v for ro, v in r["photos"].values() if ro == role and v is not None), default=float("nan"))

    for r in rows:
        sps = r["solve_seconds"] / max(r["steps"], 1)
        print(f"{r['packet']:<20} {r['steps']:>5} {sps:>7.2f} {r['seconds']:>8.1f} {r['peak_mb']:>8.0f} {r['result']:<18} "
              f"{r['fit_before']:>9.2f} -> {r['fit_after']:<8.2f} {r['hold_before']:>12.2f} -> {r['hold_after']:<8.2f} "
              f"{worst(r, 'fit'):>9.2f} {worst(r, 'holdout'):>13.2f}")
    for r in rows:   # which extensions each fit used, the new keys with their standard errors
        print(f"{r['packet']}: extensions {json.dumps(r.get('extensions'))}; photos {json.dumps(r['photos'])}; "
              f"new keys (value, s.e.) {json.dumps(r.get('new_keys'))}")
    for r in rows:   # the solve's history: best loss after each step, and each step's level
        print(f"{r['packet']}: stopping {json.dumps(r.get('stopping'))}; result {r['result']}; "
              f"losses {json.dumps(r['losses'])}; levels {json.dumps(r['levels'])}")
    if a.json:
        from lookdev.io.atomic import atomic_write_text

        atomic_write_text(a.json, json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

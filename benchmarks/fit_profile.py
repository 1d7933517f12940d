"""Where a fit's time goes: one in-process ``fit`` with JAX's compile log, summed per program.

Usage: .venv/bin/python benchmarks/fit_profile.py [PACKET] [--cache DIR|off] [--stop-rtol X] [--save F.npz]
       [--residual-ss N|quality] [--timeline]

Prints wall and CPU seconds, the load average, the fit's own timings, the photos' mean
CIEDE2000 after, and per jitted program the seconds JAX logged for tracing, for lowering and for XLA
compilation (a persistent-cache hit logs its load time there instead). Run it twice with one
``--cache`` folder for cold, then warm. ``--save``: the after images, fitted values and
standard errors, to compare two versions (``np.array_equal``).
"""
from __future__ import annotations

import argparse
import collections
import json
import logging
import os
import re
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("packet", nargs="?", default=str(ROOT / "references" / "potato-sphere"))
    ap.add_argument("--preset", default=str(ROOT / "materials" / "generic.toml"))
    ap.add_argument("--cache", default="off", help="compile cache folder (off: none)")
    ap.add_argument("--stop-rtol", type=float, default=None)
    ap.add_argument("--save", default=None)
    ap.add_argument("--residual-ss", default=None, help="fit()'s residual_ss: an integer, or 'quality'")
    ap.add_argument("--timeline", action="store_true",
                    help="also print each trace, lowering and XLA compilation over 0.2 s (env TIMELINE_MIN_S): "
                         "start and end (s after the fit began), thread, stage and program")
    a = ap.parse_args(argv)
    import jax
    import numpy as np

    sys.path.insert(0, str(ROOT))
    from lookdev.compile_cache import enable
    from lookdev.fitting.fitter import fit
    from references import board_binds

    enable(a.cache)
    jax.config.update("jax_log_compiles", True)
    secs, count = collections.defaultdict(float), collections.Counter()
    events = []   # (end time, seconds, thread, "trace|lower|compile program") of each logged stage
    pats = ((re.compile(r"Finished tracing (\S+) for jit in ([\d.e-]+) sec"), "trace"),
            (re.compile(r"Finished jaxpr to MLIR module conversion (\S+) in ([\d.e-]+) sec"), "lower"),
            (re.compile(r"Finished XLA compilation of (\S+) in ([\d.e-]+) sec"), "compile"))

    class Log(logging.Handler):
        def emit(self, rec):
            msg = rec.getMessage()
            for pat, kind in pats:
                g = pat.search(msg)
                if g:
                    secs[kind, g.group(1)] += float(g.group(2))
                    count[kind, g.group(1)] += 1
                    events.append((time.perf_counter(), float(g.group(2)), rec.threadName, f"{kind} {g.group(1)}"))

    h = Log(logging.DEBUG)
    for name in ("jax._src.interpreters.pxla", "jax._src.dispatch", "jax._src.compiler"):
        lg = logging.getLogger(name)
        lg.addHandler(h)
        lg.setLevel(logging.DEBUG)
        lg.propagate = False
    kw = {} if a.stop_rtol is None else {"stop_rtol": a.stop_rtol}
    if a.residual_ss is not None:
        kw["residual_ss"] = None if a.residual_ss == "quality" else int(a.residual_ss)
    t, c = time.perf_counter(), time.process_time()
    res = fit(a.packet, a.preset, bind=board_binds(a.packet), progress=False, **kw)
    wall, cpu = time.perf_counter() - t, time.process_time() - c
    print(f"fit {Path(a.packet).name}: wall {wall:.1f} s, cpu {cpu:.1f} s, steps {res.steps}, "
          f"load average {os.getloadavg()[0]:.1f}")
    print("timings", json.dumps({k: round(v, 2) for k, v in res.report["timings"].items()}))
    print("ΔE after", ", ".join(f"{p['name']} ({p['role']}) {p['delta_e2000_mean_after']:.4f}" for p in res.photos))
    for kind in ("trace", "lower", "compile"):
        items = sorted(((v, k[1], count[k]) for k, v in secs.items() if k[0] == kind), reverse=True)
        print(f"{kind} {sum(v for v, *_ in items):.1f} s:", "; ".join(f"{n} x{c} {v:.1f}" for v, n, c in items[:10]))
    if a.timeline:
        least = float(os.environ.get("TIMELINE_MIN_S", "0.2"))
        print(f"stages over {least:g} s (start-end s after the fit began, thread, stage program):")
        for end, sec, thread, name in events:
            if sec > least:
                print(f"  {end - t - sec:6.1f}-{end - t:6.1f}  {thread:24s} {name}")
    if a.save:
        np.savez(a.save, losses=np.asarray(res.losses),
                 **{f"img_{k}": v["after"] for k, v in res.images.items()},
                 **{f"p_{s}_{k}": np.asarray(v) for s, d in res.params.items() for k, v in d.items()},
                 **{f"se_{s}_{k}": np.asarray(v) for s, d in res.stderr.items() for k, v in d.items()})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""What a fit hands back and writes: FitResult, SLOT.toml, fit.json, PNGs, loss.png, the summary."""
from __future__ import annotations

import dataclasses
import json
import math
import time
from pathlib import Path

import numpy as np

from ..io.preset import Preset, save_preset
from .residual import RESIDUAL_DEFAULT, SCALE, UNITS


FORMAT = "lookdev-fit/1"


@dataclasses.dataclass
class FitResult:
    """Outcome of :func:`fit`.

    presets: slot -> fitted Preset (the start preset's units; sections fitted are switched on);
    params / stderr: slot -> {key: float | [r, g, b]} fitted values and standard errors in
    preset units; unconstrained: 'slot/key' the photos do not inform (flagged, not fitted);
    degenerate: groups of 'slot/key[c]' sharing a near-zero singular direction; result: the
    optimistix RESULTS name of the final level; converged; steps (all levels); seconds;
    losses (per step); photos: per photo dict(name, role, delta_e2000_mean_before/after,
    exposure_fitted); compiles: traces of the jitted step per level (1 each); report: fit.json
    content; out: the output folder or None; exit_status: see :func:`fit_status`.
    """

    presets: dict[str, Preset]
    params: dict[str, dict]
    stderr: dict[str, dict]
    unconstrained: list[str]
    degenerate: list[list[str]]
    result: str
    converged: bool
    steps: int
    seconds: float
    losses: list[float]
    levels: list[int]
    photos: list[dict]
    compiles: list[int]
    report: dict
    images: dict = dataclasses.field(default_factory=dict, repr=False)
    out: Path | None = None
    exit_status: int = 0   # lookdev fit's: 0 a preset was written, 1 a threshold asked for was missed


    def photo(self, name: str) -> dict:
        return next(p for p in self.photos if p["name"] == name)


def fit_status(rows: list[dict], result: str, max_steps: int,
               max_delta_e: float | None = None, max_holdout_delta_e: float | None = None) -> dict:
    """fit.json's outcome: ``status``, ``exit_status`` (``lookdev fit``'s) and ``reason``.

    A fitted preset is always written (best parameters seen), so the exit status is 0, also
    when a level stopped at its step limit (status "stopped at the step limit"); 1 only when a
    threshold the user asked for is missed, by ``lookdev report``'s rule
    (``tools.report.apply_thresholds``: each photo's mean CIEDE2000 inside its mask <= the
    threshold of its role; fit photos ``max_delta_e``, holdouts ``max_holdout_delta_e``; None
    = not asked). Unusable input never gets here (LookdevError, exit 2). rows: photo_rows'."""
    from ..tools.report import apply_thresholds

    inf = float("inf")
    thr = {"max_delta_e": max_delta_e, "max_holdout_delta_e": max_holdout_delta_e}
    checked = {"status": "ok", "photos": [
        {"name": r["name"], "role": r["role"], "status": "ok", "delta_e2000_mean": r["delta_e2000_mean_after"]}
        for r in rows if (max_delta_e if r["role"] != "holdout" else max_holdout_delta_e) is not None]}
    apply_thresholds(checked, inf if max_delta_e is None else max_delta_e,
                     inf if max_holdout_delta_e is None else max_holdout_delta_e)
    missed = [r for r in checked["photos"] if not r["pass"]]
    if missed:
        status, code = "threshold missed", 1
        reason = "; ".join(
            f"{r['role']} photo {r['name']}: mean CIEDE2000 "
            + ("none (no pixel inside its mask)" if r["delta_e2000_mean"] is None else f"{r['delta_e2000_mean']:.2f}")
            + f" > {'--max-holdout-delta-e' if r['role'] == 'holdout' else '--max-delta-e'} {r['threshold']:g}"
            for r in missed)
    elif result == "successful":
        status, code, reason = "converged", 0, "the solver's stopping test was met"
    elif result == "max_steps_reached":
        status, code = "stopped at the step limit", 0
        reason = f"stopped at the {max_steps}-step limit (--max-steps); the best parameters seen are written"
    else:
        status, code, reason = "stopped", 0, f"the solver stopped ({result}); the best parameters seen are written"
    if not missed and any(v is not None for v in thr.values()):
        reason += "; every photo within the thresholds asked for"
    return {"status": status, "exit_status": code, "reason": reason, "thresholds": thr}


def _mean_de(ref: np.ndarray, img: np.ndarray, mask: np.ndarray) -> float | None:
    from ..tools.metrics import delta_e2000

    if not mask.any():
        return None
    return float(delta_e2000(ref, img)[mask].mean())


def _value_out(v, spec, factor):
    s = factor ** spec.length
    if spec.size == 3:
        return [float(x) * s for x in np.asarray(v).reshape(3)]
    return float(np.asarray(v).reshape(())) * s


def _valid_name(s: str) -> bool:
    from ..io.validate import NAME_RE

    return NAME_RE.fullmatch(s) is not None


def _mean(xs):
    xs = [x for x in xs if x is not None]
    return float(np.mean(xs)) if xs else None


def write_outputs(res: FitResult, out: str | Path, inputs: tuple[Path, ...] = (), level_names=()) -> Path:
    """Write SLOT.toml (never over an input), PNGs, loss.png and fit.json (last, atomically)."""
    from ..io.atomic import atomic_write_text
    from ..io.images import write_png
    from ..tools.plots import loss_curve

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    for s, p in res.presets.items():
        save_preset(p, out / f"{s}.toml", overwrite_inputs=inputs)
    for name, ims in res.images.items():
        for kind in ("reference", "before", "after"):
            write_png(out / f"{name}.{kind}.png", ims[kind])
    space = UNITS[(res.report.get("residual") or {}).get("name", RESIDUAL_DEFAULT)].label
    loss_curve(res.losses, res.levels, out / "loss.png", level_names, title=f"{res.report['packet_name']}: {res.result}",
               space=space)
    atomic_write_text(out / "fit.json", json.dumps(_finite(res.report), indent=2, allow_nan=False, default=_json_default) + "\n")
    return out


def _finite(v):
    """JSON has no inf/NaN: non-finite numbers (e.g. the stderr of an unconstrained value) -> null."""
    if isinstance(v, dict):
        return {k: _finite(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_finite(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if math.isfinite(v) else None
    return v


def _json_default(o):
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    raise TypeError(type(o))


class _status:
    def __init__(self, con, text):
        self.con, self.text, self.cm = con, text, None

    def __enter__(self):
        if self.con is not None and self.con.is_terminal:
            self.cm = self.con.status(self.text)
            self.cm.__enter__()
        return self

    def __exit__(self, *exc):
        if self.cm is not None:
            self.cm.__exit__(*exc)


def _progress_line(con, label, space: str = RESIDUAL_DEFAULT):
    """A callback printing 'step N loss L rms E' live (terminal) or every 10 steps (log); the rms in
    the residual's ``space`` (residual.UNITS)."""
    per, unit = UNITS[space].rms_scale, UNITS[space].rms_unit
    t0 = time.perf_counter()
    best = [math.inf]

    def cb(n, acc, this):
        if math.isfinite(this):
            best[0] = min(best[0], this)
        rms = math.sqrt(2.0 * best[0]) / SCALE * per if math.isfinite(best[0]) else float("nan")
        line = (f"  [{label}] step {n:3d}  loss {best[0]:.5g}  this step {this:.5g}  "
                f"rms error {rms:.2f}{unit}  {time.perf_counter() - t0:.1f} s")
        if con.is_terminal:
            con.print(line, end="\r", highlight=False)
        elif n == 1 or n % 10 == 0:
            con.print(line, highlight=False)
    return cb


def print_summary(res: FitResult, con) -> None:
    from rich.table import Table

    r = res.report
    con.print(f"[bold]fit {r['packet_name']}[/bold]: {r['status']} ({res.result}), {res.steps} steps "
              f"({' + '.join(str(x) for x in r['steps_per_level'])}), {res.seconds:.1f} s, solver {r['solver']}")
    t = Table(title="CIEDE2000 mean inside the mask", show_lines=False)
    for c in ("photo", "role", "before", "after"):
        t.add_column(c, justify="right" if c in ("before", "after") else "left")
    for p in res.photos:
        f = lambda x: "-" if x is None else f"{x:.2f}"  # noqa: E731
        t.add_row(p["name"], p["role"], f(p["delta_e2000_mean_before"]), f(p["delta_e2000_mean_after"]))
    con.print(t)
    if r.get("status") in ("stopped at the step limit", "stopped", "threshold missed"):
        from rich.markup import escape

        con.print(f"[yellow]{'warning' if r['exit_status'] == 0 else 'failed'}:[/yellow] {escape(r['reason'])}",
                  highlight=False)
    if res.unconstrained:
        con.print(f"[yellow]unconstrained by these photos (held near the start, check them by eye):[/yellow] {', '.join(res.unconstrained)}")
        for lab, why in r.get("why_unconstrained", {}).items():
            con.print(f"  {lab}: {why}", markup=False, highlight=False)
    if res.out is not None:
        con.print(f"wrote {res.out}")

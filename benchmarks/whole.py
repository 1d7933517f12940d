"""Whole-process benchmark: what a user waits for, from the shell.

Usage: .venv/bin/python benchmarks/whole.py [--rows render,fit,demo] [--packet references/potato-sphere]

Rows (each a fresh ``lookdev`` process, timed from outside with its peak RSS):
- ``render``: ``lookdev render`` of a 1,310,720-triangle icosphere at 1024x1024, one distant
  light, a Lambertian preset, with an empty compile cache (cold);
- ``fit``: ``lookdev fit PACKET --preset materials/generic.toml``, first with an empty compile
  cache (cold), then again with the cache that run filled (warm);
- ``demo``: ``make demo`` with ``.venv`` already built (an empty compile cache).

The compile cache is pointed at a fresh temporary folder with ``LOOKDEV_COMPILE_CACHE`` so a
cold run is really cold, whatever the user's own cache holds. The scene for ``render`` is
written with trimesh and OpenImageIO only (not lookdev), into a temporary folder. For a
before/after of the pictures themselves see ``benchmarks/render_check.py``.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
LOOKDEV = str(Path(sys.executable).with_name("lookdev"))


def _big_sphere_packet(folder: Path, subdivisions: int = 8, size: int = 1024) -> Path:
    """A packet with one icosphere (20·4^subdivisions triangles), a distant light, a black photo."""
    import numpy as np
    import OpenImageIO as oiio
    import tomli_w
    import trimesh

    (folder / "geometry").mkdir(parents=True)
    (folder / "photos").mkdir()
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=10.0)
    mesh.export(folder / "geometry" / "ball.ply")
    out = oiio.ImageOutput.create(str(folder / "photos" / "key.exr"))
    out.open(str(folder / "photos" / "key.exr"), oiio.ImageSpec(size, size, 3, oiio.HALF))
    out.write_image(np.zeros((size, size, 3), np.float32))
    out.close()
    packet = {
        "format": "lookdev-packet/1", "name": "big-sphere", "units": "mm",
        "objects": [{"name": "ball", "mesh": "geometry/ball.ply", "material": "food"}],
        "photos": [{"name": "key", "file": "photos/key.exr", "colorspace": "lin_rec709", "role": "fit",
                    "camera": {"position": [0.0, 0.0, 60.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
                               "fov_y_deg": 25.0},
                    "lights": [{"kind": "distant", "direction": [-0.5, -0.5, -1.0], "color": [1.0, 1.0, 1.0],
                                "intensity": 3.0}]}],
    }
    (folder / "packet.toml").write_text(tomli_w.dumps(packet))
    presets = folder / "presets"
    presets.mkdir()
    (presets / "food.toml").write_text(tomli_w.dumps(
        {"format": "lookdev-material/1", "name": "food", "diffuse": {"color": [0.7, 0.5, 0.3]}}))
    return folder


def _timed(cmd: list[str], env: dict, cwd: Path = ROOT) -> dict:
    """Run ``cmd``; wall seconds, children's CPU seconds and peak RSS (MB), exit status."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    r = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if r.returncode != 0:
        sys.stderr.write(r.stdout[-3000:] + r.stderr[-3000:])
    return {"wall_s": wall, "cpu_s": (after.ru_utime + after.ru_stime) - (before.ru_utime + before.ru_stime),
            # kernel time apart: page faults of fresh memory are a large, load-dependent share on these VMs
            "sys_s": after.ru_stime - before.ru_stime,
            "peak_mb": after.ru_maxrss / 1024.0, "rc": r.returncode, "stdout": r.stdout, "stderr": r.stderr}


def _env(cache: Path) -> dict:
    env = dict(os.environ)
    env.setdefault("JAX_PLATFORMS", "cpu")
    env["LOOKDEV_COMPILE_CACHE"] = str(cache)
    return env


def _print_row(name: str, res: dict, note: str = "") -> None:
    print(f"| {name} | {res['wall_s']:.1f} | {res['cpu_s']:.1f} | {res['peak_mb']:.0f} | {res['rc']} | {note} |",
          flush=True)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--rows", default="render,fit,demo", help="comma-separated: render, fit, demo")
    ap.add_argument("--packet", type=Path, default=ROOT / "references" / "potato-sphere",
                    help="reference packet for the fit row")
    ap.add_argument("--subdivisions", type=int, default=8, help="icosphere level of the render row (8: 1.3M tris)")
    a = ap.parse_args(argv)
    rows = [r.strip() for r in a.rows.split(",") if r.strip()]
    # the load matters on a shared machine: say it (wall times scale with it, CPU times much less)
    print(f"whole-process benchmark on {os.cpu_count()} cores, load average "
          f"{' '.join(f'{x:.1f}' for x in os.getloadavg())}; `lookdev` = {LOOKDEV}")
    print("| process | wall s | cpu s | peak MB | exit | notes |")
    print("|---|---|---|---|---|---|")
    with tempfile.TemporaryDirectory(prefix="lookdev-whole-") as tmp:
        tmp = Path(tmp)
        if "render" in rows:
            t = time.perf_counter()
            pk = _big_sphere_packet(tmp / "big", a.subdivisions)
            made = time.perf_counter() - t
            res = _timed([LOOKDEV, "render", str(pk), "--photo", "key", "--presets", str(pk / "presets"),
                          "-o", str(tmp / "big.exr")], _env(tmp / "cache-render"))
            ntri = 20 * 4 ** a.subdivisions
            _print_row(f"render {ntri:,} tris @ 1024² (cold)", res,
                       f"of the CPU s {res['sys_s']:.1f} in the kernel; packet written in {made:.0f} s, not counted")
        if "fit" in rows:
            cache = tmp / "cache-fit"
            for label in ("cold", "warm"):
                out = tmp / f"fit-{label}"
                res = _timed([LOOKDEV, "fit", str(a.packet), "--preset", str(ROOT / "materials" / "generic.toml"),
                              "-o", str(out)], _env(cache))
                note = ""
                fj = out / "fit.json"
                if fj.exists():
                    d = json.loads(fj.read_text())
                    photos = d.get("photos", [])
                    errs = ", ".join(f"{p['name']} ({p['role']}) {p['delta_e2000_mean_after']:.2f}" for p in photos)
                    note = f"steps {d.get('steps', '?')}; ΔE {errs}"
                _print_row(f"fit {a.packet.name} ({label} compile cache)", res, note)
        if "demo" in rows:
            shutil.rmtree(ROOT / "out" / "demo", ignore_errors=True)
            res = _timed(["make", "demo"], _env(tmp / "cache-demo"))
            _print_row("make demo (.venv built, cold compile cache)", res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())

"""Shading benchmark: forward+backward of the full food model for one photo.

Scene: an icosphere 'grape' (scatter grid 64^3, softening pass, one Gummi light, reflection
cards from a rect softbox plus a sphere light, specular) at 256x256 (supersampling 1, i.e.
65k shaded points... see the table). Prints a table: static build time (G-buffer, shadow
maps, thickness map, grid layout), peak memory, and fwd+bwd wall time after compile.

    .venv/bin/python benchmarks/shading.py
"""
from __future__ import annotations

import os
import resource
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("JAX_PLATFORMS", "cpu")
sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from lookdev import shading  # noqa: E402
from lookdev.io.packet import load_packet  # noqa: E402
from lookdev.io.preset import default_preset  # noqa: E402
from lookdev.tools.rendering import RenderCache  # noqa: E402
from lookdev.extras.synth import sphere_packet  # noqa: E402


def peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def run(size: int, ss: int, grid: int) -> dict:
    lights = [
        {"kind": "rect", "position": [40.0, 45.0, 50.0], "look_at": [0.0, 0.0, 0.0], "up": [0.0, 1.0, 0.0],
         "size": [25.0, 25.0], "color": [1.0, 1.0, 1.0], "intensity": 8.0},
        {"kind": "sphere", "position": [-30.0, 10.0, -40.0], "size": [4.0], "color": [1.0, 0.9, 0.8], "intensity": 40.0,
         "gummi": 0.0},
        {"kind": "dome", "color": [1.0, 1.0, 1.0], "intensity": 0.05},
    ]
    with tempfile.TemporaryDirectory() as d:
        folder = sphere_packet(Path(d) / "bench", size=(size, size), lights=lights, subdivisions=4)
        pk = load_packet(folder)
        return {"case": "grape, full model", **_time(pk, default_preset("bench"), shading.RenderSettings(ss=ss, grid=grid),
                                                      size, grid, ss)}


def _time(pk, preset, settings, size, grid, ss) -> dict:
    """Static build, compile and median fwd+bwd (7 runs) of an image loss for one photo."""
    cache = RenderCache()
    scene = cache.scene(pk)
    t0 = time.perf_counter()
    st = shading.build_static(pk, scene, pk.photos[0], {"food": preset}, settings)
    t_static = time.perf_counter() - t0
    params = shading.preset_params({"food": preset}, st, pk.units)
    target = jnp.zeros((size, size, 3))

    def loss(p):
        return jnp.mean((shading.shade(p, st) - target) ** 2)

    f = jax.jit(jax.value_and_grad(loss))
    t0 = time.perf_counter()
    jax.block_until_ready(f(params))
    t_compile = time.perf_counter() - t0
    times = []
    for _ in range(7):
        t0 = time.perf_counter()
        jax.block_until_ready(f(params))
        times.append(time.perf_counter() - t0)
    return {"size": f"{size}x{size}", "ss": ss, "points": shading.real_points(st), "grid": grid,
            "crumb_points": int(st.crumb.pix.shape[0]) if st.crumb is not None else 0,
            "static_s": t_static, "compile_s": t_compile, "fwd_bwd_ms": 1000 * float(np.median(times)),
            "peak_mb": peak_mb()}


def run_crumb(size: int, ss: int, grid: int, crumb: bool) -> dict:
    """The gallery's torn roll with materials/bread-crumb.toml, or with its [crumb] switched off
    (bread-crust's look): the difference is the crumb term (shading/crumb.py, STEPS march steps
    per torn-face point, its static march data included in the static build)."""
    import dataclasses

    from lookdev.io.preset import load_preset
    from lookdev.tools.gallery import rig_packet, scaled_preset

    p = scaled_preset(load_preset(Path(__file__).resolve().parent.parent / "materials" / "bread-crumb.toml"), 50.0 / 90.0)
    if not crumb:
        p = dataclasses.replace(p, sections=p.sections - {"crumb"}, values={**p.values, "crumb.amount": 0.0})
    with tempfile.TemporaryDirectory() as d:
        pk = load_packet(rig_packet(Path(d) / "roll", "roll", 50.0, px=size))
        return {"case": "torn roll, bread-crumb" if crumb else "torn roll, [crumb] off",
                **_time(pk, p, shading.RenderSettings(ss=ss, grid=grid), size, grid, ss)}


def main() -> None:
    rows = [run(256, 1, 64), run(256, 2, 64), run_crumb(256, 1, 64, False), run_crumb(256, 1, 64, True)]
    cols = ["case", "size", "ss", "points", "crumb_points", "grid", "static_s", "compile_s", "fwd_bwd_ms", "peak_mb"]
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        print("| " + " | ".join(f"{r[c]:.3f}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")


if __name__ == "__main__":
    main()

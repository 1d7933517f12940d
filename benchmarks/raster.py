"""Rasterizer benchmark: icospheres at several resolutions, plus a Lambert forward+backward.

Usage: .venv/bin/python benchmarks/raster.py [--quick] [--repeats N]
Each row runs in its own subprocess so its peak RSS (resource.getrusage ru_maxrss) is its own;
"base RSS" is the process after imports and mesh creation, before any rasterization.
Wall and CPU times are medians of N warm runs (default 20; after the first, compiling, call: the
few calls after a compile run 2-3x slower, so a median of 5 reads high); "compile" is
the first call's wall time minus the warm median. The icosphere rows time `rasterize` plus
`interpolate` of the vertex normals (a G-buffer, as the user calls them); before the issue #14
raster pass (branch `raster`) they timed `rasterize` alone.
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

ROWS = [(4, 256), (4, 1024), (6, 256), (6, 1024), (8, 256), (8, 1024)]


def _rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _scene(sub: int):
    import numpy as np
    import trimesh

    from lookdev.geometry import camera

    m = trimesh.creation.icosphere(subdivisions=sub)
    V = np.asarray(m.vertices, np.float32)
    F = np.asarray(m.faces, np.int32)
    view = camera.view_matrix([0.0, 0.0, 3.0], [0.0, 0.0, 0.0], [0.0, 1.0, 0.0])
    proj = camera.perspective(45.0, 1.0, 0.1, 10.0)
    return V, F, view, proj


def run_raster(sub: int, res: int, repeats: int) -> dict:
    """What a user calls for a G-buffer: rasterize, then interpolate the vertex normals."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from lookdev.geometry import camera, raster

    V, F, view, proj = _scene(sub)
    clip = camera.to_clip(V, view, proj)
    normals = jnp.asarray(V / np.linalg.norm(V, axis=1, keepdims=True))

    def frame():
        r = raster.rasterize(clip, F, (res, res))
        return r, raster.interpolate(normals, r, F)

    base = _rss_mb()
    t = time.perf_counter()
    jax.block_until_ready(frame())
    first = time.perf_counter() - t
    ts, cs = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        r, n = frame()
        jax.block_until_ready((r, n))
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    wall = float(np.median(ts))
    cov = float((np.asarray(r.tri_id) >= 0).mean())
    return dict(name=f"icosphere sub {sub} ({len(F)} tris) @ {res}x{res}", wall=wall, cpu=float(np.median(cs)),
                compile=first - wall,
                base=base, peak=_rss_mb(), note=f"coverage {cov:.2f}, min {min(ts) * 1e3:.0f} ms")


def run_lambert(sub: int, res: int, repeats: int) -> dict:
    """Forward + backward: image = antialias(albedo * max(n.l, 0)) vs a target, grads w.r.t.
    albedo (3,) and vertex positions (V,3) (through barycentrics and the AA edge positions)."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from lookdev.geometry import camera, raster

    V, F, view, proj = _scene(sub)
    clip0 = camera.to_clip(V, view, proj)
    base = _rss_mb()
    t = time.perf_counter()
    rast = raster.rasterize(clip0, F, (res, res))
    topo = raster.antialias_topology(F)
    segs = raster.antialias_segments(clip0, F, topo, (res, res))
    jax.block_until_ready(rast)
    setup = time.perf_counter() - t
    light = jnp.asarray([0.4, 0.6, 0.7]) / np.linalg.norm([0.4, 0.6, 0.7])
    normals = jnp.asarray(V / np.linalg.norm(V, axis=1, keepdims=True))
    target = jnp.full((res, res, 3), 0.3, jnp.float32)
    viewj, projj = jnp.asarray(view), jnp.asarray(proj)

    @jax.jit
    def loss(albedo, verts):
        clip = camera.to_clip(verts, viewj, projj)
        r = rast._replace(bary=raster.barycentrics(clip, F, rast.tri_id))
        n = raster.interpolate(normals, r, F)
        n = n / jnp.sqrt(jnp.maximum(jnp.sum(n * n, -1, keepdims=True), 1e-12))
        img = albedo * jnp.maximum(n @ light, 0.0)[..., None]
        img = jnp.where((r.tri_id >= 0)[..., None], img, 0.05)
        img = raster.antialias(img, r, clip, F, topo, segs)
        return jnp.mean((img - target) ** 2)

    g = jax.jit(jax.grad(loss, argnums=(0, 1)))
    args = (jnp.asarray([0.8, 0.5, 0.3]), jnp.asarray(V))
    t = time.perf_counter()
    jax.block_until_ready(g(*args))
    first = time.perf_counter() - t
    ts, cs = [], []
    for _ in range(repeats):
        t, c = time.perf_counter(), time.process_time()
        out = g(*args)
        jax.block_until_ready(out)
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    wall = float(np.median(ts))
    gv = float(jnp.abs(out[1]).sum())
    return dict(name=f"Lambert fwd+bwd, sub {sub} ({len(F)} tris) @ {res}x{res}", wall=wall, cpu=float(np.median(cs)),
                compile=first - wall, base=base, peak=_rss_mb(),
                note=f"static setup (raster+AA segs) {setup * 1e3:.0f} ms, |dL/dV|={gv:.2e}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=20)   # the 2-3 calls after a compile run 2-3x slower
    ap.add_argument("--quick", action="store_true", help="skip the 1.3M-triangle rows")
    ap.add_argument("--one", nargs=3, metavar=("KIND", "SUB", "RES"), help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:
        kind, sub, res = a.one[0], int(a.one[1]), int(a.one[2])
        fn = run_raster if kind == "raster" else run_lambert
        print(json.dumps(fn(sub, res, a.repeats)))
        return
    jobs = [("raster", s, r) for s, r in ROWS if not (a.quick and s == 8)] + [("lambert", 6, 512)]
    print(f"load average at start: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores "
          "(wall times stretch under load; cpu = process CPU time, all threads)")
    print(f"{'case':<44} {'wall ms':>9} {'cpu ms':>8} {'compile s':>10} {'base MB':>8} {'peak MB':>8}  notes")
    for kind, sub, res in jobs:
        p = subprocess.run([sys.executable, __file__, "--one", kind, str(sub), str(res), "--repeats", str(a.repeats)],
                           capture_output=True, text=True)
        if p.returncode:
            print(f"{kind} {sub} {res}: FAILED\n{p.stderr[-2000:]}")
            continue
        d = json.loads(p.stdout.strip().splitlines()[-1])
        print(f"{d['name']:<44} {d['wall'] * 1e3:>9.1f} {d['cpu'] * 1e3:>8.1f} {d['compile']:>10.2f} "
              f"{d['base']:>8.0f} {d['peak']:>8.0f}  {d['note']}")


if __name__ == "__main__":
    main()

"""Time lookdev.scatter.iir_gaussian forward and forward+backward on a 64^3 x C grid.

Usage: JAX_PLATFORMS=cpu python benchmarks/bench_iir.py [--channels 3] [--repeat 10]
Reports the median wall time in ms for method "matrix" (default) and "scan".
"""
import argparse
import os
import statistics
import time

os.environ.setdefault("JAX_PLATFORMS", "cpu")

import jax
import jax.numpy as jnp
import numpy as np

from lookdev.shading.scatter import iir_gaussian


def bench(fn, *args, repeat=10):
    """(median wall ms, median process CPU ms): on a shared, overloaded machine the CPU time
    (all threads) is the steadier figure; uncontended wall time lies between CPU/cores and it."""
    jax.block_until_ready(fn(*args))  # compile
    ts, cs = [], []
    for _ in range(repeat):
        t, c = time.perf_counter(), time.process_time()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
        cs.append(time.process_time() - c)
    return 1e3 * statistics.median(ts), 1e3 * statistics.median(cs)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--channels", type=int, default=3)
    ap.add_argument("--size", type=int, default=64)
    ap.add_argument("--repeat", type=int, default=10)
    a = ap.parse_args()
    n = a.size
    g = jnp.asarray(np.random.default_rng(0).random((n, n, n, a.channels)), jnp.float32)
    w = jnp.asarray(np.random.default_rng(1).random((n, n, n, a.channels)), jnp.float32)
    for method in ("matrix", "scan"):
        fwd = jax.jit(lambda g, s: iir_gaussian(g, s, method))
        loss = lambda g, s: jnp.sum(iir_gaussian(g, s, method) * w)  # noqa: E731
        both = jax.jit(jax.value_and_grad(loss, argnums=(0, 1)))
        tf = bench(fwd, g, jnp.float32(3.0), repeat=a.repeat)
        tb = bench(both, g, jnp.float32(3.0), repeat=a.repeat)
        print(f"{method:6s} {n}^3x{a.channels}: forward {tf[0]:7.1f} ms wall ({tf[1]:7.1f} cpu)   "
              f"forward+backward {tb[0]:7.1f} ms wall ({tb[1]:7.1f} cpu)   load {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()

"""The exported-program cache (compile_cache.exported): the fit's residual and Jacobian are
traced once per machine, not once per process. Its key must name everything the trace depends
on, be the same in another process, and a program read back must compute what the traced one
does; the fit through it must match the fit without it."""
from __future__ import annotations

import os
import subprocess
import sys

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from lookdev import compile_cache as cc
from lookdev.shading.scatter import GridLayout


class _Mod(eqx.Module):
    w: jax.Array
    tag: tuple = eqx.field(static=True)


def _static(tag=(1, "a")):
    dyn, static = eqx.partition(_Mod(jnp.ones(3), tag), eqx.is_array)
    return static


ARGS = (jax.ShapeDtypeStruct((4,), jnp.float32), jax.ShapeDtypeStruct((2, 3), jnp.int32))


@pytest.fixture
def cache_folder(tmp_path):
    """``tmp_path`` made private (a folder the exported-program cache accepts); afterwards JAX's
    compile-cache folder is restored and the loaded programs are forgotten."""
    old = jax.config.jax_compilation_cache_dir
    tmp_path.chmod(0o700)
    yield tmp_path
    jax.config.update("jax_compilation_cache_dir", old)
    cc._LOADED.clear()


def test_program_key_names_every_part():
    base = cc.program_key("p", _static(), ARGS)
    assert cc.program_key("p", _static(), ARGS) == base
    others = [
        cc.program_key("q", _static(), ARGS),                                  # the program
        cc.program_key("p", _static((1, "b")), ARGS),                          # a static field
        cc.program_key("p", _static((1.0, "a")), ARGS),                        # 1.0 is not 1
        cc.program_key("p", (_static(), GridLayout((0.0, 0.0, 0.0), 1.0, (8, 8, 8))), ARGS),
        cc.program_key("p", (_static(), GridLayout((0.0, 0.0, 0.0), 1.0, (8, 8, 9))), ARGS),
        cc.program_key("p", _static(), (jax.ShapeDtypeStruct((5,), jnp.float32), ARGS[1])),        # a shape
        cc.program_key("p", _static(), (jax.ShapeDtypeStruct((4,), jnp.float16), ARGS[1])),        # a dtype
        cc.program_key("p", _static(), (jax.ShapeDtypeStruct((4,), jnp.float32, weak_type=True), ARGS[1])),
        cc.program_key("p", (_static(), np.arange(3)), ARGS),                  # numpy values by content
        cc.program_key("p", (_static(), np.arange(3) + 1), ARGS),
    ]
    assert len({base, *others}) == len(others) + 1


@pytest.mark.parametrize("bad", [lambda x: x, object()])
def test_program_key_refuses_what_it_cannot_write_down(bad):
    with pytest.raises(cc.Uncacheable):
        cc.program_key("p", (_static(), bad), ARGS)
    assert cc.exported("p", lambda x: x, bad, (jnp.ones(2),), folder=".") is None


KEY_CHILD = """
import jax, jax.numpy as jnp
from lookdev import compile_cache as cc
static = ({"b": frozenset({"x", "y", "z"}), "a": ("s", 2)}, jax.tree_util.tree_structure({"k": 1, "j": (2, None)}))
print(cc.program_key("p", static, (jax.ShapeDtypeStruct((4,), jnp.float32),)))
"""


def test_program_key_is_the_same_in_another_process():
    keys = set()
    for seed in ("1", "2"):   # string and frozenset hashing differ between these processes
        env = dict(os.environ, JAX_PLATFORMS="cpu", PYTHONHASHSEED=seed)
        r = subprocess.run([sys.executable, "-c", KEY_CHILD], capture_output=True, text=True, env=env, timeout=300)
        assert r.returncode == 0, r.stderr[-2000:]
        keys.add(r.stdout.split()[-1])
    assert len(keys) == 1


def test_a_program_read_back_computes_what_the_traced_one_does(tmp_path):
    calls = []

    def fn(x, y):
        calls.append(1)   # Python runs only when fn is traced
        return jnp.cumsum(jnp.sin(x) * y[0].astype(jnp.float32).sum()), x @ jnp.ones((4, 2))

    x, y = jnp.linspace(0.0, 1.0, 4), jnp.arange(6, dtype=jnp.int32).reshape(2, 3)
    want = jax.jit(fn)(x, y)
    assert len(calls) == 1
    cc._LOADED.clear()
    jax.clear_caches()   # JAX's own trace cache would answer the export's trace
    got = cc.exported("t", fn, ("v1",), (x, y), folder=tmp_path)(x, y)
    assert len(calls) == 2 and len(list(tmp_path.glob("t-*.jaxexport"))) == 1
    cc._LOADED.clear()   # as a new process would: nothing in memory, the file on disk
    jax.clear_caches()
    again = cc.exported("t", fn, ("v1",), (x, y), folder=tmp_path)(x, y)
    assert len(calls) == 2   # read back, not traced
    for a, b, c in zip(want, got, again):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
        np.testing.assert_array_equal(np.asarray(b), np.asarray(c))
    # a torn file is exported again, not trusted
    f = next(tmp_path.glob("t-*.jaxexport"))
    f.write_bytes(f.read_bytes()[:100])
    cc._LOADED.clear()
    jax.clear_caches()
    torn = cc.exported("t", fn, ("v1",), (x, y), folder=tmp_path)(x, y)
    assert len(calls) == 3
    np.testing.assert_array_equal(np.asarray(torn[0]), np.asarray(want[0]))
    # a different static is another program
    cc.exported("t", fn, ("v2",), (x, y), folder=tmp_path)
    assert len(list(tmp_path.glob("t-*.jaxexport"))) == 2
    # off: no program, the caller traces
    assert cc.exported("t", fn, ("v1",), (x, y), folder=None) is None


@pytest.fixture(scope="module")
def small_sphere(tmp_path_factory):
    from test_fit import ball, make_packet, truth

    from lookdev.extras import synth

    # 28 px: a size no other test fits, so the first fit here exports its own program
    return make_packet(tmp_path_factory.mktemp("exported-sphere"), {"food": truth()},
                       [synth.SynthObject("ball", ball(), "food")], size=28)


def _fit(packet):
    from test_fit import FIT_KEYS, perturbed, truth

    from lookdev.fitting.fitter import TRACES, fit

    before = TRACES["residual"]
    res = fit(packet, perturbed(truth(), FIT_KEYS), params=",".join(FIT_KEYS), max_steps=12, quality="draft",
              progress=False)
    return res, TRACES["residual"] - before


def _same(a, b):
    assert a.steps == b.steps and a.losses == b.losses
    for slot in a.params:
        for k in a.params[slot]:
            np.testing.assert_array_equal(np.asarray(a.params[slot][k]), np.asarray(b.params[slot][k]), err_msg=k)
    for name in a.images:
        np.testing.assert_array_equal(a.images[name]["after"], b.images[name]["after"], err_msg=name)


def test_a_fit_in_a_new_process_reads_its_residual_instead_of_tracing_it(small_sphere, cache_folder):
    jax.config.update("jax_compilation_cache_dir", str(cache_folder))
    cc._LOADED.clear()
    jax.clear_caches()
    first, traced = _fit(small_sphere)
    assert traced == 1 and len(list((cache_folder / cc.EXPORTED).glob("fit-residual-jacobian-*"))) == 1
    cc._LOADED.clear()   # a new process: JAX's trace caches and the loaded programs empty
    jax.clear_caches()
    second, traced = _fit(small_sphere)
    assert traced == 0
    _same(first, second)
    jax.config.update("jax_compilation_cache_dir", None)   # the cache off: traced as before
    assert cc.exported_dir() is None
    jax.clear_caches()
    plain, traced = _fit(small_sphere)
    assert traced == 1
    _same(first, plain)


def test_a_raster_read_back_is_the_traced_raster(cache_folder, monkeypatch):
    """``rasterize``'s one-kernel program (raster._raster_one) goes through the exported-program
    cache: a process that finds it on disk runs it without tracing the tile classes' Python
    (raster._cover), and its triangle ids, barycentrics and depths are those of the raster with
    the cache off, bit for bit (a near-plane-clipped mesh included: the extra triangles' slots)."""
    import trimesh

    from lookdev.geometry import camera as C, raster as R

    m = trimesh.creation.icosphere(3, radius=1.0)
    V, F = np.asarray(m.vertices, np.float32), np.asarray(m.faces, np.int32)
    cases = []
    for eye in ((0.0, 0.3, 4.0), (0.0, 0.0, 0.9)):   # the second view has vertices behind the near plane
        view, proj = C.camera_matrices(eye, (0, 0, 0), (0, 1, 0), 40.0, 72, 88, 0.5, 10.0)
        cases.append(C.to_clip(V, view, proj))
    covers = []
    real_cover = R._cover

    def counted(*a, **k):
        covers.append(1)
        return real_cover(*a, **k)

    monkeypatch.setattr(R, "_cover", counted)
    jax.config.update("jax_compilation_cache_dir", None)   # off: the plain jitted program
    cc._LOADED.clear()
    jax.clear_caches()
    want = [R.rasterize(c, F, (72, 88)) for c in cases]
    assert covers
    jax.config.update("jax_compilation_cache_dir", str(cache_folder))
    for new_process in (False, True):
        cc._LOADED.clear()
        jax.clear_caches()
        covers.clear()
        got = [R.rasterize(c, F, (72, 88)) for c in cases]
        assert bool(covers) is not new_process, len(covers)   # traced to export it, then read back
        assert list(cache_folder.glob(f"{cc.EXPORTED}/raster-one-*.jaxexport"))
        for a, b in zip(want, got):
            for x, y in zip(a, b):
                np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
        assert int((np.asarray(got[0].tri_id) >= 0).sum()) > 500


def test_a_shadow_lookup_read_back_is_the_traced_lookup(cache_folder, monkeypatch):
    """The PCF shadow kernel (shadows._pcf_visibility) goes through the exported-program cache: a
    process that finds it on disk runs it without tracing it, and the visibilities of an
    orthographic and a perspective map are those of the kernel with the cache off, bit for bit."""
    import trimesh

    from lookdev.geometry import shadows as S

    m = trimesh.creation.icosphere(2, radius=3.0)
    V = np.asarray(m.vertices, np.float64) + [0.0, 8.0, 0.0]
    board = np.array([[-30, 0, -30], [30, 0, -30], [30, 0, 30], [-30, 0, 30]], np.float64)
    verts = np.concatenate([V, board])
    faces = np.concatenate([np.asarray(m.faces), len(V) + np.array([[0, 2, 1], [0, 3, 2]])]).astype(np.int64)
    bounds = np.stack([verts.min(0), verts.max(0)])
    maps = [S.directional_shadow((0.3, -1.0, 0.2), verts, faces, bounds, 128),
            S.point_shadow((2.0, 15.0, 1.0), verts, faces, bounds, 128)]
    rng = np.random.default_rng(3)
    p = np.concatenate([rng.uniform(-12, 12, (700, 1)), np.zeros((700, 1)), rng.uniform(-12, 12, (700, 1))], 1)
    n = np.tile([0.0, 1.0, 0.0], (700, 1))
    traces = []
    real = S._pcf_visibility

    def counted(*a, **k):
        traces.append(1)   # a Python call of the jitted kernel: a trace, or a call with the cache off
        return real(*a, **k)

    monkeypatch.setattr(S, "_pcf_visibility", counted)
    jax.config.update("jax_compilation_cache_dir", None)
    cc._LOADED.clear()
    want = S.visibility_batch([(mp, np.arange(700)) for mp in maps], p, n)
    assert traces and all(0.0 < float(w.mean()) < 1.0 for w in want)   # each map shadows some points
    jax.config.update("jax_compilation_cache_dir", str(cache_folder))
    for new_process in (False, True):
        cc._LOADED.clear()
        jax.clear_caches()
        traces.clear()
        got = S.visibility_batch([(mp, np.arange(700)) for mp in maps], p, n)
        assert bool(traces) is not new_process, len(traces)   # traced to export it, then read back
        assert len(list(cache_folder.glob(f"{cc.EXPORTED}/pcf-visibility-*.jaxexport"))) == 2   # ortho, persp
        for a, b in zip(want, got):
            np.testing.assert_array_equal(a, b)

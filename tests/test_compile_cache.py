"""The persistent compile cache: where it lives, that a second process loads what the first
compiled, and that a folder others may write to is refused."""
import os
import subprocess
import sys
from pathlib import Path

import pytest

from lookdev import compile_cache as cc

CHILD = """
import jax, jax.numpy as jnp
from lookdev import compile_cache as cc
hits = []
jax.monitoring.register_event_listener(lambda name, **kw: hits.append(name))
path = cc.enable()
f = jax.jit(lambda x: jnp.sin(x) * jnp.cos(x[::-1]) + jnp.cumsum(x))
f(jnp.arange(257.0)).block_until_ready()
print("PATH", path)
print("HITS", sum(h == "/jax/compilation_cache/cache_hits" for h in hits))
"""


def _child(env):
    full = dict(os.environ, JAX_PLATFORMS="cpu", **env)
    full.pop("JAX_COMPILATION_CACHE_DIR", None)   # the test suite's own cache must not answer
    r = subprocess.run([sys.executable, "-c", CHILD], capture_output=True, text=True, env=full, timeout=300)
    assert r.returncode == 0, r.stderr[-2000:]
    out = dict(line.split(" ", 1) for line in r.stdout.splitlines() if line[:4] in ("PATH", "HITS"))
    return out["PATH"], int(out["HITS"]), r.stderr


def test_resolve_order(monkeypatch, tmp_path):
    monkeypatch.delenv(cc.ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cc.resolve() == tmp_path / "xdg" / "lookdev" / "jax"
    monkeypatch.setenv(cc.ENV, str(tmp_path / "env"))
    assert cc.resolve() == tmp_path / "env"
    assert cc.resolve(str(tmp_path / "flag")) == tmp_path / "flag"      # the flag wins
    assert cc.resolve("off") is None
    monkeypatch.setenv(cc.ENV, "off")
    assert cc.resolve() is None


def test_second_process_loads_what_the_first_compiled(tmp_path):
    cache = tmp_path / "cache"
    path, hits, _ = _child({cc.ENV: str(cache)})
    assert Path(path) == cache and any(cache.iterdir())
    assert hits == 0
    assert oct(cache.stat().st_mode & 0o777) == "0o700"
    _, hits, _ = _child({cc.ENV: str(cache)})
    assert hits >= 1


def test_disabled_cache_writes_nothing(tmp_path):
    path, hits, _ = _child({cc.ENV: "off", "XDG_CACHE_HOME": str(tmp_path)})
    assert path == "None" and hits == 0
    assert not (tmp_path / "lookdev").exists()


@pytest.mark.skipif(not hasattr(os, "getuid"), reason="POSIX permissions")
def test_a_folder_others_may_write_is_refused(tmp_path):
    shared = tmp_path / "shared"
    shared.mkdir()
    shared.chmod(0o777)
    path, hits, err = _child({cc.ENV: str(shared)})
    assert path == "None"
    assert "is writable by other users; compiling without it" in err
    assert not any(shared.iterdir())


def test_enabled_before_jax_is_imported(tmp_path):
    """The CLI enables the cache before anything imports JAX (so `packet check` never does): JAX
    then takes the folder from the environment, and a second process still loads from it."""
    code = ("from lookdev import compile_cache as cc\n"
            "import sys\n"
            "cc.enable()\n"
            "assert 'jax' not in sys.modules\n"
            "import jax, jax.numpy as jnp\n"
            "hits = []\n"
            "jax.monitoring.register_event_listener(lambda name, **kw: hits.append(name))\n"
            "jax.jit(lambda x: jnp.sin(x) * 2 + jnp.cumsum(x))(jnp.arange(100.0)).block_until_ready()\n"
            "print('HITS', hits.count('/jax/compilation_cache/cache_hits'))\n")
    env = dict(os.environ, JAX_PLATFORMS="cpu", **{cc.ENV: str(tmp_path / "c")})
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    runs = [subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, timeout=300)
            for _ in range(2)]
    assert all(r.returncode == 0 for r in runs), runs[0].stderr[-2000:]
    assert [r.stdout.split()[-1] for r in runs][0] == "0" and int(runs[1].stdout.split()[-1]) >= 1

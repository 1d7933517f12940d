"""The package layout keeps its promises: no import cycle, a public API that shadows no module,
and a command line that does not import JAX (or numpy) before it has read its arguments."""
import ast
import importlib
import pkgutil
import subprocess
import sys
from pathlib import Path

import networkx as nx

import lookdev

ROOT = Path(lookdev.__file__).resolve().parent


def _import_graph() -> nx.DiGraph:
    """Module -> modules it imports (module level and inside functions), within lookdev."""
    mods = {}
    for f in ROOT.rglob("*.py"):
        rel = f.relative_to(ROOT.parent).with_suffix("")
        is_pkg = rel.name == "__init__"
        mods[".".join(rel.parts[:-1] if is_pkg else rel.parts)] = (f, is_pkg)
    g = nx.DiGraph()
    for name, (f, is_pkg) in mods.items():
        g.add_node(name)
        pkg = name if is_pkg else name.rsplit(".", 1)[0]
        for node in ast.walk(ast.parse(f.read_text())):
            targets = []
            if isinstance(node, ast.ImportFrom):
                base = pkg.split(".")[:len(pkg.split(".")) - node.level + 1] if node.level else []
                mod = ".".join(base + ([node.module] if node.module else [])) if node.level else node.module
                subs = [f"{mod}.{a.name}" for a in node.names]
                # "from pkg import submodule" loads the submodule (the package is already loading)
                targets += subs + ([] if all(s in mods for s in subs) else [mod])
            elif isinstance(node, ast.Import):
                targets += [a.name for a in node.names]
            g.add_edges_from((name, t) for t in targets if t in mods and t != name)
    return g


def test_no_import_cycle():
    g = _import_graph()
    assert len(g) > 30
    assert list(nx.simple_cycles(g)) == []
    # the layering: io imports nothing above it, geometry nothing from shading / fitting / tools;
    # compile_cache (the machine's program caches) uses only io, so any layer may use it
    assert all(b.startswith("lookdev.io") for b in g.successors("lookdev.compile_cache"))
    for a, b in g.edges:
        if a.startswith("lookdev.io."):
            assert b.startswith("lookdev.io"), (a, b)
        if a.startswith("lookdev.geometry."):
            assert b.split(".")[1] in ("io", "geometry", "compile_cache"), (a, b)


def test_public_names_resolve_and_shadow_no_module():
    modules = {m.name for m in pkgutil.iter_modules(lookdev.__path__)}
    assert {"io", "geometry", "shading", "fitting", "tools", "extras", "cli"} <= modules
    for name in lookdev.__all__:
        assert name not in modules, name
        assert getattr(lookdev, name) is not None
    assert lookdev.fit is importlib.import_module("lookdev.fitting").fit
    assert lookdev.report.__name__ == "run_report" and callable(lookdev.render)
    assert lookdev.__version__ == importlib.metadata.version("lookdev")


def test_help_imports_neither_jax_nor_numpy():
    code = ("import sys\nfrom lookdev.cli import main\n"
            "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
            "print('jax' in sys.modules, 'numpy' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "False False"

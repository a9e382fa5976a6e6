"""The package layout is the architecture: layers import only downwards, nothing imports in a circle,
production code never imports the test helpers, and no module grows past ~500 lines.

Layers, bottom up: ``wamkit.core`` (interfaces, registry, config, plan, tokens, masks, MoT, flow)
imports nothing else of wamkit; ``wamkit.components`` (the built-in plugins) imports core;
``wamkit.runtime`` (data, train, eval) imports both; ``wamkit.cli`` and the top-level modules
import anything but ``wamkit.testing``; ``wamkit.testing`` may import anything and is imported by
no production module. Every import counts, also those inside functions.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import wamkit

PKG = Path(wamkit.__file__).resolve().parent
MAX_LINES = 500
ALLOWED = {  # layer -> layers it may import
    "core": {"core"},
    "components": {"core", "components"},
    "runtime": {"core", "components", "runtime"},
    "cli": {"core", "components", "runtime", "cli", "top"},
    "top": {"core", "components", "runtime", "cli", "top"},
    "testing": {"core", "components", "runtime", "cli", "top", "testing"},
}


def _module(path: Path) -> str:
    parts = ("wamkit",) + path.relative_to(PKG).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _layer(module: str) -> str:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in ALLOWED and parts[1] != "top" and (
        len(parts) > 2 or (PKG / parts[1]).is_dir()) else "top"


MODULES = {_module(p): p for p in PKG.rglob("*.py")}


def _imports(module: str) -> set[str]:
    """Every wamkit module ``module`` imports (``from X import y`` counts ``X.y`` when that is a module)."""
    path = MODULES[module]
    pkg = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found |= {a.name for a in node.names if a.name.split(".")[0] == "wamkit"}
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                up = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                base = ".".join(up + ([base] if base else []))
            if base.split(".")[0] != "wamkit":
                continue
            subs = {f"{base}.{a.name}" for a in node.names if f"{base}.{a.name}" in MODULES}
            found |= subs or {base}
            if subs and len(subs) < len(node.names):
                found.add(base)
    return {m for m in found if m in MODULES and m != module}


GRAPH = {m: _imports(m) for m in MODULES}


def test_layers_import_only_downwards():
    bad = [f"{m} ({_layer(m)}) imports {d} ({_layer(d)})" for m, deps in sorted(GRAPH.items()) for d in sorted(deps)
           if _layer(d) not in ALLOWED[_layer(m)]]
    assert not bad, "imports that run up a layer:\n" + "\n".join(bad)


def test_no_import_circles():
    # Tarjan's strongly connected components; a package importing its own sub-modules is not a circle
    index, low, stack, on, sccs, counter = {}, {}, [], set(), [], [0]

    def visit(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in GRAPH[v]:
            if w.startswith(v + "."):
                continue
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                sccs.append(sorted(comp))

    for m in sorted(GRAPH):
        if m not in index:
            visit(m)
    assert not sccs, "modules that import each other in a circle:\n" + "\n".join(" <-> ".join(c) for c in sccs)


def test_production_code_does_not_import_the_test_helpers():
    bad = [f"{m} imports {d}" for m, deps in sorted(GRAPH.items()) if _layer(m) != "testing"
           for d in sorted(deps) if _layer(d) == "testing"]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("module", sorted(MODULES))
def test_module_size(module):
    n = len(MODULES[module].read_text().splitlines())
    assert n <= MAX_LINES, f"{MODULES[module].relative_to(PKG.parent)} has {n} lines (at most {MAX_LINES}): split it"


def test_the_layer_rules_see_every_layer():
    layers = {_layer(m) for m in MODULES}
    assert {"core", "components", "runtime", "cli", "testing", "top"} <= layers
    assert _layer("wamkit.core.interfaces") == "core" and _layer("wamkit.api") == "top"
    assert "wamkit.core.interfaces" in GRAPH["wamkit.core.plan"]  # the graph sees real imports


def test_shipped_plugins_use_only_the_public_api():
    """Every shipped plugin imports wamkit only through ``wamkit.api`` (or, for the lerobot bridges,
    ``wamkit.interop``); so does the test plugin."""
    root = PKG.parent
    files = [*root.glob("plugins/*/wamkit_*/**/*.py"), *root.glob("plugins/*/lerobot_*/**/*.py"),
             *root.glob("tests/plugins/*/wamkit_*/**/*.py")]
    bad = []
    for f in files:  # the plugins' own packages (their tests may use the test helpers)
        for node in ast.walk(ast.parse(f.read_text())):
            mods = ([a.name for a in node.names] if isinstance(node, ast.Import)
                    else [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else [])
            bad += [f"{f.relative_to(root)}: {m}" for m in mods
                    if m.split(".")[0] == "wamkit" and m not in ("wamkit", "wamkit.api", "wamkit.interop")]
    assert files and not bad, "\n".join(bad)


def test_the_public_api_exports_what_it_lists():
    import wamkit.api as api

    missing = [n for n in api.__all__ if not hasattr(api, n)]
    assert not missing and {"PredictionTarget", "StreamTarget", "ConfigError", "MtWamMask", "hookimpl"} <= set(api.__all__)
    # the API reaches into the layers below only: core and components, plus the CLI helpers
    assert all(_layer(m) in {"core", "components", "cli"} for m in GRAPH["wamkit.api"]), GRAPH["wamkit.api"]

"""The import rules of ARCHITECTURE.md, read off the source: which layer may import which, and no cycles.

Every ``import`` statement counts, also those inside functions (the project imports heavy dependencies where
they are used), so a rule cannot be dodged by moving an import into a function.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from conftest import REPO

# Import name -> folder (the user's layout keeps app/ and web/; they install as kppaf_app and kppaf_web).
PACKAGES = {"kppaf_core": REPO / "kppaf_core", "kppaf_app": REPO / "app", "kppaf_web": REPO / "web"}
BROWSER_PACKAGES = ("kppaf_app", "kppaf_web", "viser", "fastapi", "starlette", "uvicorn")
TOP_LAYER = "kppaf_core.cli"
LEAVES = ("kppaf_core.geometry", "kppaf_core.atomic", "kppaf_core.config", "kppaf_core.hosts")


def _module_files() -> dict[str, Path]:
    out = {}
    for name, folder in PACKAGES.items():
        for path in sorted(folder.rglob("*.py")):
            parts = list(path.relative_to(folder).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts = parts[:-1]
            out[".".join([name, *parts])] = path
    return out


MODULES = _module_files()


def _is_package(module: str) -> bool:
    return MODULES.get(module, Path()).name == "__init__.py"


def _imports(module: str, path: Path) -> set[str]:
    """Every module ``module`` imports (absolute names; ``from a import b`` gives ``a.b`` when that is a
    module of the project, else ``a``)."""
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    package = module if _is_package(module) else module.rpartition(".")[0]
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")
                anchor = anchor[: len(anchor) - (node.level - 1)]
                base = ".".join([*anchor, base] if base else anchor)
            for alias in node.names:
                full = f"{base}.{alias.name}"
                found.add(full if full in MODULES else base)
    return found


GRAPH = {m: _imports(m, p) for m, p in MODULES.items()}


def _in(module: str, package: str) -> bool:
    return module == package or module.startswith(package + ".")


def _library() -> list[str]:
    return [m for m in MODULES if _in(m, "kppaf_core") and not _in(m, TOP_LAYER)]


def test_the_module_list_is_real():
    # Guards the rules below against a walk that finds nothing (a moved folder, a renamed package).
    assert {"kppaf_core.geometry", "kppaf_core.inference.predict", "kppaf_core.cli.main", "kppaf_web.api",
            "kppaf_app.state"} <= set(MODULES)
    assert "kppaf_core.inference.peaks" in GRAPH["kppaf_core.inference.predict"]


@pytest.mark.parametrize("module", _library())
def test_the_library_never_imports_the_cli_or_the_browser_packages(module):
    bad = sorted(i for i in GRAPH[module] if _in(i, TOP_LAYER) or any(_in(i, b) for b in BROWSER_PACKAGES))
    assert not bad, f"{module} imports {bad}: only kppaf_core.cli may (ARCHITECTURE.md)"


@pytest.mark.parametrize("module", _library())
def test_the_library_never_prints_or_parses_arguments(module):
    tree = ast.parse(MODULES[module].read_text(encoding="utf-8"))
    calls = [n.lineno for n in ast.walk(tree)
             if isinstance(n, ast.Call) and isinstance(n.func, ast.Name) and n.func.id == "print"]
    parsers = sorted(i for i in GRAPH[module] if i in ("argparse", "tyro", "typer", "click"))
    assert not calls and not parsers, f"{module}: print() at lines {calls}, imports {parsers}"


@pytest.mark.parametrize("module", [m for m in MODULES if _in(m, "kppaf_app") or _in(m, "kppaf_web")])
def test_the_browser_packages_use_the_library_not_the_cli(module):
    bad = sorted(i for i in GRAPH[module] if _in(i, TOP_LAYER))
    assert not bad, f"{module} imports {bad}"
    other = "kppaf_web" if _in(module, "kppaf_app") else "kppaf_app"
    assert not [i for i in GRAPH[module] if _in(i, other)], f"{module} imports {other}"


@pytest.mark.parametrize("module", [m for m in LEAVES if m in MODULES])
def test_leaf_modules_import_no_other_project_module(module):
    project = sorted(i for i in GRAPH[module] if any(_in(i, p) for p in PACKAGES) and i != module)
    assert not project, f"{module} should be a leaf, imports {project}"
    assert "torch" not in {i.split(".")[0] for i in GRAPH[module]}


def test_there_are_no_import_cycles():
    # Tarjan's strongly connected components over the project's modules.
    edges = {m: sorted(i for i in deps if i in MODULES and i != m) for m, deps in GRAPH.items()}
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in edges[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                cycles.append(sorted(comp))

    for v in sorted(edges):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"

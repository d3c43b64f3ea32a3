"""No import circles inside any package under src/.

The graph is built from the source with ``ast``, so it sees every import: at module level, inside functions
(deferred imports that hide a circle from the interpreter) and under ``if TYPE_CHECKING`` (a circle of types is
still a circle of subjects). An edge ``a -> b`` means module ``a`` imports module ``b`` of the same package;
importing ``p.q.r`` also runs the ``__init__`` of ``p.q``, so that package is a target as well unless it encloses
``a`` itself (a package ``__init__`` that re-exports its own modules is not a circle).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"


def _packages() -> dict[str, Path]:
    """Top-level import name -> its folder, for every ament package under src/ (src/<dist>/<name>/__init__.py)."""
    return {init.parent.name: init.parent for init in sorted(SRC.glob("*/*/__init__.py"))}


def _modules(root: Path) -> dict[str, Path]:
    """Dotted module name -> file for every module of the package at ``root`` (subpackages included)."""
    out = {}
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root.parent).with_suffix("")
        parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
        if all((root.parent / Path(*parts[:k]) / "__init__.py").is_file() for k in range(1, len(parts))):
            out[".".join(parts)] = path
    return out


def _is_package(name: str, modules: dict[str, Path]) -> bool:
    return name in modules and modules[name].name == "__init__.py"


def _imported(name: str, tree: ast.AST, modules: dict[str, Path]) -> set[str]:
    """The package's modules that module ``name`` imports, anywhere in its source."""
    here = name if _is_package(name, modules) else name.rpartition(".")[0]
    targets: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = here.split(".")[: len(here.split(".")) - (node.level - 1)]
                base = ".".join(base_parts + ([node.module] if node.module else []))
            else:
                base = node.module or ""
            for alias in node.names:
                sub = f"{base}.{alias.name}"
                targets.add(sub if sub in modules else base)
    edges = set()
    own = {".".join(name.split(".")[:k]) for k in range(1, name.count(".") + 1)}  # the packages enclosing ``name``
    for target in targets:
        parts = target.split(".")
        for k in range(1, len(parts) + 1):
            mod = ".".join(parts[:k])
            if mod in modules and mod != name and (k == len(parts) or mod not in own):
                edges.add(mod)
    return edges


def import_graph(package: str) -> dict[str, set[str]]:
    """Module -> the modules of the same package it imports."""
    modules = _modules(_packages()[package])
    return {name: _imported(name, ast.parse(path.read_text(), str(path)), modules) for name, path in modules.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle as a list of modules (first = last), or None."""
    state: dict[str, int] = {}  # 1 on the current path, 2 done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state:
            found = visit(start)
            if found:
                return found
    return None


def test_every_package_is_found() -> None:
    assert {"drift_forecast", "hpf_planner", "hpf_controller", "hpf_bringup"} <= set(_packages())


@pytest.mark.parametrize("package", sorted(_packages()))
def test_no_import_cycle(package: str) -> None:
    cycle = find_cycle(import_graph(package))
    assert cycle is None, f"{package}: import circle " + " -> ".join(cycle or [])


def test_the_checker_sees_deferred_and_relative_imports(tmp_path: Path) -> None:
    # a circle closed only by an import inside a function, through a subpackage's __init__, is found
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("from .inner import thing\n")
    (pkg / "sub" / "inner.py").write_text("from ..top import other\nthing = 1\n")
    (pkg / "top.py").write_text("other = 2\n\ndef f():\n    from .sub import inner\n")
    modules = _modules(pkg)
    graph = {n: _imported(n, ast.parse(p.read_text()), modules) for n, p in modules.items()}
    assert graph["pkg.top"] == {"pkg.sub", "pkg.sub.inner"}
    assert graph["pkg.sub"] == {"pkg.sub.inner"}
    assert find_cycle(graph) is not None
    (pkg / "top.py").write_text("other = 2\n")
    graph = {n: _imported(n, ast.parse(p.read_text()), modules) for n, p in modules.items()}
    assert find_cycle(graph) is None

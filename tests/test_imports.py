"""The package's import structure: inference does not pull in the simulator, and no module imports
itself back through others (issue 20: the house split by job)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import asyncevgs

PACKAGE = Path(asyncevgs.__file__).parent


def _module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _is_type_checking(test: ast.expr) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imports(tree: ast.AST, here: str, is_package: bool, modules: set[str]) -> set[str]:
    """Modules of ``modules`` that ``tree`` imports, at module level or inside functions (both run when
    the code does); ``if TYPE_CHECKING:`` blocks are left out (they never run). ``from X import Y`` names
    the module X.Y where that is a module, else X; a package's ``__init__`` is an edge only where it is
    named itself (importing ``a.b.c`` runs ``a.b``'s ``__init__``, but that is no import of ``a.b``'s own
    code by ``a.b.c``, and lazy ``__getattr__`` imports of a package would read as false circles)."""
    out: set[str] = set()
    package = here if is_package else here.rpartition(".")[0]

    def visit(node: ast.AST) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                for sub in child.orelse:
                    visit_one(sub)
                continue
            visit_one(child)

    def visit_one(node: ast.AST) -> None:
        if isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name in modules)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - (node.level - 1)]
                base = ".".join(anchor + ([base] if base else []))
            for a in node.names:
                if f"{base}.{a.name}" in modules:
                    out.add(f"{base}.{a.name}")
                elif base in modules:
                    out.add(base)
        visit(node)

    visit(tree)
    out.discard(here)
    return out


def import_graph() -> dict[str, set[str]]:
    """{module: the asyncevgs modules it imports} over every .py file of the package."""
    files = {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}
    modules = set(files)
    return {m: _imports(ast.parse(p.read_text(), str(p)), m, p.name == "__init__.py", modules) for m, p in files.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One circle of ``graph`` as [a, b, ..., a], or None (depth-first search, three colours)."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def dfs(m: str) -> list[str] | None:
        state[m] = 1
        path.append(m)
        for n in sorted(graph.get(m, ())):
            if state.get(n) == 1:
                return path[path.index(n) :] + [n]
            if n not in state and (c := dfs(n)):
                return c
        path.pop()
        state[m] = 2
        return None

    for m in sorted(graph):
        if m not in state and (c := dfs(m)):
            return c
    return None


def test_import_graph_has_no_circle():
    """Edges: every import of an ``asyncevgs`` module, at module level and inside functions alike (a
    function-local import only delays the circle to the call); ``if TYPE_CHECKING:`` imports do not count."""
    graph = import_graph()
    assert (
        "asyncevgs.e2v.run" in graph and "asyncevgs.e2v.run" in graph["asyncevgs.e2v.cli"]
    )  # the walk sees function-local imports
    cycle = find_cycle(graph)
    assert cycle is None, "import circle: " + " -> ".join(cycle)


def test_find_cycle_finds_one():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set(), "c": {"a", "b"}}) is None


def test_e2v_run_does_not_load_the_simulator():
    code = "import sys, asyncevgs.e2v.run; print(sorted(m for m in sys.modules if m == 'asyncevgs.synth' or m.startswith('asyncevgs.synth.')))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120).stdout.strip()
    assert out == "[]", f"importing asyncevgs.e2v.run loads {out}"


def test_inference_modules_do_not_import_training_or_the_simulator():
    """Statically, over every module of ``asyncevgs.e2v`` outside ``training``: no path of imports (function-local
    ones included) reaches ``asyncevgs.synth`` or ``asyncevgs.e2v.training``, except from the CLI (which wires both)."""
    graph = import_graph()
    for m in sorted(graph):
        if not m.startswith("asyncevgs.e2v") or m.startswith("asyncevgs.e2v.training") or m == "asyncevgs.e2v.cli":
            continue
        seen, todo = set(), [m]
        while todo:
            cur = todo.pop()
            for n in graph[cur]:
                assert not n.startswith(("asyncevgs.synth", "asyncevgs.e2v.training")), f"{m} reaches {n} (through {cur})"
                if n not in seen:
                    seen.add(n)
                    todo.append(n)

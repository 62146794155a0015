"""No two modules of the project import each other, directly or around a circle (lazy imports in
functions count: a circle there is still two concerns that cannot be read apart)."""

from __future__ import annotations

import ast
from pathlib import Path

from package_imports import REPO


def module_graph(repo: Path = REPO) -> dict[str, set[str]]:
    """Module -> the project modules it imports (``from a import b`` is ``a.b`` when that is a module)."""
    files: dict[str, Path] = {}
    for path in (repo / "src").glob("*/*/**/*.py"):
        rel = path.relative_to(repo / "src").parts[1:]  # drop the ament package folder
        if rel[-1] == "setup.py":
            continue
        parts = list(rel[:-1]) + ([] if rel[-1] == "__init__.py" else [rel[-1][:-3]])
        files[".".join(parts)] = path
    graph: dict[str, set[str]] = {}
    for mod, path in files.items():
        package = mod if path.name == "__init__.py" else mod.rpartition(".")[0]
        targets: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = node.module or ""
                if node.level:
                    up = package.split(".")[: len(package.split(".")) - node.level + 1]
                    base = ".".join(up + ([base] if base else []))
                names = [f"{base}.{a.name}" if f"{base}.{a.name}" in files else base for a in node.names]
            else:
                continue
            targets |= {n for n in names if n in files and n != mod}
        graph[mod] = targets
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_module_imports_around_a_circle():
    circles = cycles(module_graph())
    assert not circles, "import circles (move what both need into a module both import):\n" + "\n".join(
        " <-> ".join(c) for c in circles
    )


def test_the_walk_finds_a_circle_through_lazy_and_relative_imports(tmp_path):
    pkg = tmp_path / "src" / "apr_x" / "apr_x"
    pkg.mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from .b import g\n")
    (pkg / "b.py").write_text("from apr_x import a\n")
    (pkg / "c.py").write_text("import apr_x.a\n")
    graph = module_graph(tmp_path)
    assert graph["apr_x.a"] == {"apr_x.b"} and graph["apr_x.c"] == {"apr_x.a"}
    assert cycles(graph) == [["apr_x.a", "apr_x.b"]]

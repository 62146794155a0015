"""Every absolute import in a package's sources, module level or not (shared by the package tests)."""

from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def dotted_imports(pkg: str, repo: Path = REPO) -> list[tuple[Path, str, int, bool]]:
    """(file, dotted module, line, at module level) for every import in ``src/pkg``'s sources.

    ``from a.b import c`` counts as ``a.b.c`` (``c`` may be a module); a relative import is
    reported as ``.`` + its module so a caller can refuse it."""
    found: list[tuple[Path, str, int, bool]] = []
    for path in sorted((repo / "src" / pkg).rglob("*.py")):
        if path.name == "setup.py":
            continue
        tree = ast.parse(path.read_text(), str(path))
        top = {id(n) for n in tree.body}  # module level, or in a module-level try/except
        for n in tree.body:
            if isinstance(n, ast.Try):
                top |= {id(c) for c in n.body + [c for h in n.handlers for c in h.body]}
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names = [f"{node.module}.{a.name}" for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = ["." * node.level + (node.module or "")]
            else:
                continue
            found += [(path, name, node.lineno, id(node) in top) for name in names]
    return found


def imports(pkg: str, repo: Path = REPO) -> dict[str, list[tuple[str, bool]]]:
    """Top-level module -> [(file:line, at module level)] for every absolute import in the package."""
    found: dict[str, list[tuple[str, bool]]] = {}
    for path, name, line, at_top in dotted_imports(pkg, repo):
        if name.startswith("."):
            continue
        found.setdefault(name.split(".")[0], []).append((f"{path.relative_to(repo)}:{line}", at_top))
    return found

"""The packages form one-way layers: apr_hand at the bottom, capture and retarget as siblings on it,
sim on retarget (the live mirror retargets in its own process, ``hand_mirror retarget:=inline``),
apr_learning on top; inside apr_sim, its sub-packages too (world <- env <- the rest). Every import
counts, lazy ones inside functions included."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest
from package_imports import REPO, dotted_imports, imports

# package -> the APR packages it may import (apr_msgs, the message definitions, is open to all).
MAY_IMPORT: dict[str, set[str]] = {
    "apr_hand": set(),
    "apr_capture": {"apr_hand"},
    "apr_retarget": {"apr_hand"},
    "apr_sim": {"apr_hand", "apr_retarget"},
    "apr_learning": {"apr_hand", "apr_capture", "apr_retarget", "apr_sim"},
    "apr_bringup": {"apr_hand", "apr_capture", "apr_retarget", "apr_sim"},
}


def apr_arrows(pkg: str, repo: Path = REPO) -> list[tuple[str, str]]:
    """(file:line, imported APR package) for every import of another APR package in ``pkg``."""
    return [
        (where, module)
        for module, sites in sorted(imports(pkg, repo).items())
        if module in MAY_IMPORT and module != pkg
        for where, _at_module_level in sites
    ]


def test_every_package_has_a_layer():
    on_disk = {p.parent.name for p in (REPO / "src").glob("*/package.xml")} - {"apr_msgs"}
    assert on_disk == set(MAY_IMPORT), f"add {sorted(on_disk - set(MAY_IMPORT))} to MAY_IMPORT (or remove it)"


@pytest.mark.parametrize("pkg", sorted(MAY_IMPORT))
def test_imports_run_one_way(pkg):
    wrong = [f"{where} imports {top}" for where, top in apr_arrows(pkg) if top not in MAY_IMPORT[pkg]]
    allowed = sorted(MAY_IMPORT[pkg]) or "no APR package"
    assert not wrong, f"{pkg} may import only {allowed}:\n" + "\n".join(wrong)


def test_the_checker_sees_lazy_imports(tmp_path):
    """A function-level import is an arrow too: the walk must not stop at module level."""
    pkg = tmp_path / "src" / "apr_hand" / "apr_hand"
    pkg.mkdir(parents=True)
    (pkg / "lazy.py").write_text("def f():\n    from apr_sim.env.piano_env import PianoEnv\n    return 1\n")
    assert apr_arrows("apr_hand", tmp_path) == [("src/apr_hand/apr_hand/lazy.py:2", "apr_sim")]


# apr_sim's sub-packages, by concern -> the sub-packages they may import (world <- env <- the rest).
SIM_MAY_IMPORT: dict[str, set[str]] = {
    "world": set(),
    "env": {"world"},
    "batched": {"world", "env"},
    "vec": {"world", "env", "batched"},
    "media": {"world", "env"},
    "serve": {"world", "env", "media"},
    "adapters": {"world", "env", "vec", "media"},
}
# The only modules at apr_sim's top: the package docstring and the old paths of the two nodes.
SIM_TOP_MODULES = {"__init__", "piano_sim", "policy_server"}


def sim_arrows(repo: Path = REPO) -> list[tuple[str, str, str]]:
    """(file:line, importing sub-package or top module, imported apr_sim sub-package) for every
    import of apr_sim inside apr_sim; relative imports come back with the sub-package '.'."""
    root = repo / "src" / "apr_sim" / "apr_sim"
    arrows = []
    for path, name, line, _at_top in dotted_imports("apr_sim", repo):
        if not path.is_relative_to(root):
            continue
        rel = path.relative_to(root)
        source = rel.parts[0] if len(rel.parts) > 1 else rel.stem
        where = f"{path.relative_to(repo)}:{line}"
        if name.startswith("."):
            arrows.append((where, source, "."))
        elif name.split(".")[0] == "apr_sim":
            arrows.append((where, source, name.split(".")[1]))
    return arrows


def test_sim_subpackages_are_the_listed_ones():
    root = REPO / "src" / "apr_sim" / "apr_sim"
    subs = {p.parent.name for p in root.glob("*/__init__.py")}
    assert subs == set(SIM_MAY_IMPORT), f"add {sorted(subs - set(SIM_MAY_IMPORT))} to SIM_MAY_IMPORT"
    top = {p.stem for p in root.glob("*.py")}
    assert top == SIM_TOP_MODULES, f"modules at apr_sim's top, not shims: {top - SIM_TOP_MODULES}"
    for sub in subs:
        assert ast.get_docstring(ast.parse((root / sub / "__init__.py").read_text())), f"{sub}/__init__.py"


def test_sim_imports_run_world_env_then_the_rest():
    wrong = []
    for where, source, target in sim_arrows():
        if target == ".":
            wrong.append(f"{where}: relative import (write it absolute, so this check sees it)")
        elif source in SIM_MAY_IMPORT and target != source and target not in SIM_MAY_IMPORT[source]:
            wrong.append(f"{where}: apr_sim.{source} imports apr_sim.{target}")
        elif source in SIM_TOP_MODULES - {"__init__"} and target != "serve":
            wrong.append(f"{where}: the entry shim {source} imports apr_sim.{target} (only serve)")
    order = "apr_sim: world <- env <- batched <- vec; env <- {media, serve, adapters}"
    assert not wrong, order + ":\n" + "\n".join(wrong)


def test_the_sim_checker_sees_an_arrow_the_wrong_way(tmp_path):
    pkg = tmp_path / "src" / "apr_sim" / "apr_sim" / "world"
    pkg.mkdir(parents=True)
    (pkg / "bad.py").write_text("import numpy\n\n\ndef f():\n    from apr_sim.env.episode import play\n")
    (pkg / "rel.py").write_text("from . import bad\n")
    assert sim_arrows(tmp_path) == [
        ("src/apr_sim/apr_sim/world/bad.py:5", "world", "env"),
        ("src/apr_sim/apr_sim/world/rel.py:1", "world", "."),
    ]

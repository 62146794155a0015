"""The packages form one-way layers: apr_hand at the bottom, capture/retarget/sim as siblings on it,
apr_learning on top. Every import counts, lazy ones inside functions included."""

from __future__ import annotations

from pathlib import Path

import pytest
from package_imports import REPO, imports

# package -> the APR packages it may import (apr_msgs, the message definitions, is open to all).
MAY_IMPORT: dict[str, set[str]] = {
    "apr_hand": set(),
    "apr_capture": {"apr_hand"},
    "apr_retarget": {"apr_hand"},
    "apr_sim": {"apr_hand"},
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
    (pkg / "lazy.py").write_text("def f():\n    from apr_sim.env import PianoEnv\n    return PianoEnv\n")
    assert apr_arrows("apr_hand", tmp_path) == [("src/apr_hand/apr_hand/lazy.py:2", "apr_sim")]

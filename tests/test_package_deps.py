"""Every package.xml declares what its package imports (rosdep keys, or a pip-only comment), and no more."""

from __future__ import annotations

import re
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from package_imports import imports

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("apr_hand", "apr_capture", "apr_retarget", "apr_sim", "apr_learning", "apr_bringup")
ROS_PACKAGES = {  # import name == ROS package name == rosdep key
    "rclpy", "std_msgs", "sensor_msgs", "geometry_msgs", "visualization_msgs", "rosgraph_msgs",
    "builtin_interfaces", "ament_index_python", "launch", "launch_ros",
    "apr_msgs", "apr_hand", "apr_capture", "apr_retarget", "apr_sim", "apr_learning",
}  # fmt: skip
# import name -> what package.xml names: a rosdep key (python3-*) or, for pip-only ones, the pip name.
THIRD_PARTY = {
    "numpy": "python3-numpy",
    "cryptography": "python3-cryptography",
    "yaml": "python3-yaml",
    "ruamel": "python3-ruamel.yaml",
    "matplotlib": "python3-matplotlib",
    "scipy": "python3-scipy",
    "tqdm": "python3-tqdm",
    "websockets": "websockets",
    "rosbags": "rosbags",
    "lz4": "lz4",
    "backports": "backports.zstd",
    "mujoco": "mujoco",
    "mink": "mink",
    "quadprog": "quadprog",
    "mido": "mido",
    "imageio_ffmpeg": "imageio-ffmpeg",
    "torch": "torch",
    "tensorboard": "tensorboard",
    "gymnasium": "gymnasium",
}
NEWER_STDLIB = {"compression"}  # Python 3.14's compression.zstd (with a backports fallback)
# Declared without an import: what the package's executables or launch files need at run time.
RUN_ONLY = {"apr_bringup": {"apr_capture", "apr_retarget", "apr_sim", "ros2launch"}}


def declared(pkg: str) -> tuple[set[str], set[str], set[str]]:
    """(rosdep keys from <depend>/<exec_depend>, pip-only names, optional names) of package.xml."""
    text = (REPO / "src" / pkg / "package.xml").read_text()
    root = ET.fromstring(text)
    keys = {e.text.strip() for tag in ("depend", "exec_depend") for e in root.iter(tag)}

    def listed(label: str) -> set[str]:
        return {w for m in re.findall(rf"<!--\s*{label}:([^>]*?)-->", text) for w in m.split()}

    return keys, listed("pip-only"), listed("optional")


@pytest.mark.parametrize("pkg", PACKAGES)
def test_package_xml_matches_imports(pkg):
    keys, pip_only, optional = declared(pkg)
    problems = []
    used: set[str] = set()
    for module, sites in sorted(imports(pkg).items()):
        if module == pkg or module in sys.stdlib_module_names or module in NEWER_STDLIB:
            continue
        where = ", ".join(w for w, _ in sites[:3])
        if module in optional:
            eager = [w for w, top in sites if top]
            if eager:
                problems.append(f"{module} is listed as optional but imported at module level ({eager})")
            continue
        if module in ROS_PACKAGES:
            need, have = module, keys
        elif module in THIRD_PARTY:
            need = THIRD_PARTY[module]
            have = keys if need.startswith("python3-") else pip_only
        else:
            problems.append(
                f"{where} imports {module!r}, unknown to THIRD_PARTY here: add its rosdep key (or pip "
                f"name) to the table and to src/{pkg}/package.xml"
            )
            continue
        used.add(need)
        if need not in have:
            how = (
                f"<exec_depend>{need}</exec_depend>" if have is keys else f"'{need}' in the pip-only comment"
            )
            problems.append(f"{where} imports {module!r}: add {how} to src/{pkg}/package.xml")
    unused = (keys | pip_only) - used - RUN_ONLY.get(pkg, set())
    if unused:
        problems.append(f"src/{pkg}/package.xml declares {sorted(unused)}, which {pkg} never imports")
    assert not problems, "\n".join(problems)


def test_pip_only_packages_are_pinned():
    pinned = (REPO / "requirements.txt").read_text() + (REPO / "scripts" / "install.sh").read_text()
    names = {n for pkg in PACKAGES for n in declared(pkg)[1]}
    assert names, "no pip-only comment found: the package.xml format changed?"
    missing = [n for n in sorted(names) if not re.search(rf"(^|[\s\"']){re.escape(n)}==", pinned, re.M)]
    assert not missing, f"pip-only packages not pinned in requirements.txt / install.sh: {missing}"

"""The launch files of apr_bringup, checked without ``launch`` (not on PyPI): they parse, name real
console scripts, and set only parameters their nodes declare, with the declared types. The nodes,
started with the YAML files, list exactly the parameters of their ``PARAMS`` table and hold the
YAML's values."""

from __future__ import annotations

import ast
import importlib
import os
import re
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest
import yaml
from sim_nodes_helpers import RosClient, write_policy

REPO = Path(__file__).resolve().parents[1]
BRINGUP = REPO / "src" / "apr_bringup"
LAUNCH_FILES = sorted((BRINGUP / "launch").glob("*.launch.py"))
PACKAGES_WITH_NODES = ("apr_capture", "apr_retarget", "apr_sim")
BUILTIN_PARAMS = {"use_sim_time", "start_type_description_service"}  # every rclpy node has them


def console_scripts(pkg: str) -> dict[str, str]:
    """Executable name -> module, from the package's setup.py console_scripts."""
    text = (REPO / "src" / pkg / "setup.py").read_text()
    return dict(re.findall(r'"\s*(\w+)\s*=\s*([\w.]+):\w+\s*"', text))


@dataclass
class LaunchedNode:
    """One ``Node(...)`` of a launch file, as far as the source says."""

    package: str
    executable: str
    name: str
    param_keys: set[str] = field(default_factory=set)  # keys of the dicts passed in parameters=[...]
    uses_params_file: bool = False


def _const(node: ast.AST | None) -> object:
    return node.value if isinstance(node, ast.Constant) else None


def _dict_keys(fn: ast.FunctionDef) -> dict[str, set[str]]:
    """Variable name -> string keys it gets in ``fn``: ``v = {...}`` and ``v["k"] = ...``."""
    keys: dict[str, set[str]] = {}
    for node in ast.walk(fn):
        if not isinstance(node, ast.Assign):
            continue
        for target in node.targets:
            if isinstance(target, ast.Name) and isinstance(node.value, ast.Dict):
                keys.setdefault(target.id, set()).update(_const(k) for k in node.value.keys)
            elif isinstance(target, ast.Subscript) and isinstance(target.value, ast.Name):
                keys.setdefault(target.value.id, set()).add(_const(target.slice))
    return keys


def parse_launch(path: Path) -> tuple[ast.Module, list[LaunchedNode]]:
    """The module's AST and its Node(...) calls (package/executable/name must be literals)."""
    tree = ast.parse(path.read_text(), str(path))
    found = []
    for fn in [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef)]:
        dicts = _dict_keys(fn)
        for call in ast.walk(fn):
            if not (isinstance(call, ast.Call) and getattr(call.func, "id", None) == "Node"):
                continue
            kw = {k.arg: k.value for k in call.keywords}
            fields = [_const(kw.get(k)) for k in ("package", "executable", "name")]
            assert all(isinstance(v, str) for v in fields), f"{path.name}: Node() without literal names"
            node = LaunchedNode(*fields)
            params = kw.get("parameters")
            assert isinstance(params, ast.List), f"{path.name}: {node.name} parameters is not a list"
            for item in params.elts:
                if isinstance(item, ast.Dict):
                    node.param_keys |= {_const(k) for k in item.keys}
                elif isinstance(item, ast.Name) and item.id in dicts:
                    node.param_keys |= dicts[item.id]
                elif isinstance(item, ast.Call) and getattr(item.func, "id", "") == "LaunchConfiguration":
                    assert _const(item.args[0]) == "params_file", ast.dump(item)
                    node.uses_params_file = True
                elif isinstance(item, ast.Name):
                    node.uses_params_file = True  # params = LaunchConfiguration("params_file")
                else:
                    pytest.fail(f"{path.name}: cannot read parameters item {ast.dump(item)}")
            found.append(node)
    return tree, found


def module_constant(tree: ast.Module, name: str) -> object:
    for node in tree.body:
        if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", None) == name:
            return ast.literal_eval(node.value)
    raise AssertionError(f"no module-level {name} = ... literal")


def node_params(package: str, executable: str) -> dict[str, tuple[object, str]]:
    """The PARAMS table of the module behind ``ros2 run package executable``."""
    module = console_scripts(package)[executable]
    return importlib.import_module(module).PARAMS


def yaml_sections(path: Path) -> dict[str, dict]:
    """Node name -> ros__parameters of a ROS 2 parameter file keyed ``/**/name``."""
    data = yaml.safe_load(path.read_text())
    out = {}
    for key, section in data.items():
        assert key.startswith("/**/"), f"{path.name}: key {key!r} should be /**/<node> (any namespace)"
        out[key[len("/**/") :]] = section["ros__parameters"]
    return out


def _same_type(value: object, default: object) -> bool:
    """ROS parameter types do not convert: an int for a double parameter is rejected at start-up."""
    if isinstance(default, list):
        return isinstance(value, list)
    return type(value) is type(default)


def test_launch_files_exist_and_are_installed():
    names = {p.name for p in LAUNCH_FILES}
    assert {"capture.launch.py", "sim.launch.py", "mirror.launch.py"} <= names, names
    setup = (BRINGUP / "setup.py").read_text()
    assert '"/launch", sorted(glob("launch/*.launch.py"))' in setup
    assert '"/config", sorted(glob("config/*.yaml"))' in setup


@pytest.mark.parametrize("path", LAUNCH_FILES, ids=lambda p: p.name)
def test_launch_file_names_console_scripts_and_declared_parameters(path):
    tree, nodes = parse_launch(path)
    names = {n.name for n in nodes}
    assert "generate_launch_description" in {f.name for f in tree.body if isinstance(f, ast.FunctionDef)}
    imported = {n.module.split(".")[0] for n in ast.walk(tree) if isinstance(n, ast.ImportFrom) and n.module}
    assert imported <= {"launch", "launch_ros", "apr_hand"}, imported  # apr_hand: topic names
    want = {"capture.launch.py": {"quest_bridge", "hand_markers", "hand_retargeter", "reference_recorder"}}
    want["sim.launch.py"] = {"piano_sim", "policy_server"}
    want["mirror.launch.py"] = {"quest_bridge", "hand_markers", "hand_retargeter", "hand_mirror"}
    assert names == want[path.name], names
    sections = yaml_sections(BRINGUP / "config" / str(module_constant(tree, "PARAMS_FILE")))
    assert set(sections) <= names, (
        f"YAML sections for nodes the launch file does not start: {set(sections) - names}"
    )
    for node in nodes:
        assert node.package in PACKAGES_WITH_NODES
        assert node.executable in console_scripts(node.package), (
            f"{path.name}: {node.executable} is not a console script of {node.package}"
        )
        assert node.uses_params_file, f"{node.name} does not get the YAML file"
        params = node_params(node.package, node.executable)
        undeclared = node.param_keys - set(params)
        assert not undeclared, f"{path.name} sets {undeclared} on {node.name}, which it does not declare"
        for key, value in sections.get(node.name, {}).items():
            assert key in params, f"{path.name}'s YAML sets {key!r} on {node.name}, which it does not declare"
            assert _same_type(value, params[key][0]), f"{node.name}.{key}: {value!r} vs {params[key][0]!r}"


# ---------------------------------------------------------------- the real nodes, with the YAML files
def _call(client: RosClient, srv_type, name: str, request, timeout: float = 30.0):
    cli = client.node.create_client(srv_type, name)
    assert client.wait(cli.service_is_ready, timeout), f"service {name} never came up"
    future = cli.call_async(request)
    assert client.wait(future.done, timeout), f"{name} did not answer"
    client.node.destroy_client(cli)
    return future.result()


def _value(msg) -> object:
    from rclpy.parameter import parameter_value_to_python

    return parameter_value_to_python(msg)


def test_nodes_started_with_the_yaml_files_declare_exactly_their_params(tmp_path, spawn, pianomime_dir):
    from rcl_interfaces.srv import GetParameters, ListParameters

    ns0 = f"/launch_test_{os.getpid()}"
    policy = write_policy(tmp_path / "p.pt", 12)
    # The flags a launch file would pass, plus what a test needs (free ports, a bag, a short song).
    extra = {
        "quest_bridge": ["--port", "0", "--udp-port", "0"],
        "reference_recorder": ["--out", str(tmp_path / "bag")],
        "piano_sim": ["--songs-dir", str(pianomime_dir), "--realtime", "--max-steps", "2000"],
        "policy_server": ["--checkpoint", str(policy)],
        "hand_mirror": ["--out", str(tmp_path / "mirror"), "--audio", "off"],
    }
    started = {}
    for path in LAUNCH_FILES:  # each launch file's graph in its own namespace (node names repeat)
        ns = f"{ns0}_{path.name.split('.')[0]}"
        tree, nodes = parse_launch(path)
        params_file = BRINGUP / "config" / str(module_constant(tree, "PARAMS_FILE"))
        sections = yaml_sections(params_file)
        for node in nodes:
            module = console_scripts(node.package)[node.executable]
            cmd = [sys.executable, "-m", module, *extra.get(node.name, [])]
            cmd += ["--ros-args", "--params-file", str(params_file), "-r", f"__ns:={ns}"]
            started[(ns, node.name)] = (spawn(cmd), node, sections.get(node.name, {}))
    client = RosClient("launch_param_check", namespace="/")
    try:
        for (ns, name), (proc, node, section) in started.items():
            listed = _call(client, ListParameters, f"{ns}/{name}/list_parameters", ListParameters.Request())
            names = set(listed.result.names) - BUILTIN_PARAMS
            assert names == set(node_params(node.package, node.executable)), (name, names)
            keys = sorted(section)
            got = _call(
                client, GetParameters, f"{ns}/{name}/get_parameters", GetParameters.Request(names=keys)
            )
            values = dict(zip(keys, map(_value, got.values), strict=True))
            # The test's own flags win over the file.
            overridden = {f[2:].replace("-", "_") for f in extra.get(name, []) if f.startswith("--")}
            assert {k: v for k, v in values.items() if k not in overridden} == {
                k: v for k, v in section.items() if k not in overridden
            }, name
            assert proc.poll() is None, f"{name} exited: {proc.communicate(timeout=5)[0][-2000:]}"
    finally:
        client.close()

"""The project's layering, checked on the source (no ROS needed).

* Only ``*_node.py`` modules import ROS (rclpy, the message packages, rosidl), and the two modules
  holding what every node process shares (``wtp_sim/ros_runtime.py``: the node ``main``, the executor;
  ``wtp_sim/ros_coroutine.py``: the coroutine driver and its rclpy workarounds).
* Dependencies point one way: ``wtp_sim`` imports no other wtp package; ``wtp_planner`` and
  ``wtp_reactive`` import nothing from ``wtp_meta``; no node module imports another package's node
  module, except the module that composes the whole graph in one process.
* Every ``package.xml`` declares what its package imports (wtp packages and ROS packages).
"""

from __future__ import annotations

import ast
import xml.etree.ElementTree as ElementTree
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SRC = ROOT / "ros_ws" / "src"
PACKAGES = ("wtp_sim", "wtp_planner", "wtp_reactive", "wtp_meta")
ROS_MODULES = (
    "rclpy",
    "wtp_msgs",
    "std_msgs",
    "sensor_msgs",
    "builtin_interfaces",
    "rcl_interfaces",
    "diagnostic_msgs",
    "lifecycle_msgs",
)
ROS_PREFIXES = ("rosidl",)
RUNTIME = ("wtp_sim/wtp_sim/ros_runtime.py", "wtp_sim/wtp_sim/ros_coroutine.py")
"""The modules besides the nodes that import ROS: what every node process shares."""
COMPOSER = "wtp_meta/bringup/composed_node.py"
"""The one module allowed to import other packages' node modules: composing them is its job."""
ALLOWED = {
    "wtp_sim": set(),
    "wtp_planner": {"wtp_sim"},
    "wtp_reactive": {"wtp_sim"},
    "wtp_meta": {"wtp_sim", "wtp_planner", "wtp_reactive"},
}


def is_ros_module(name: str) -> bool:
    top = name.split(".")[0]
    return top in ROS_MODULES or top.startswith(ROS_PREFIXES)


def imports(path: Path) -> list[tuple[int, str]]:
    """``(line, module)`` for every absolute import in ``path`` (imports inside functions included)."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            found += [(node.lineno, alias.name) for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            found.append((node.lineno, node.module))
    return found


def ros_imports(path: Path) -> list[str]:
    return [f"{line}: {name}" for line, name in imports(path) if is_ros_module(name)]


def package_files(package: str) -> list[Path]:
    return sorted((SRC / package / package).rglob("*.py"))


def checked_files() -> list[Path]:
    return sorted([*(p for pkg in PACKAGES for p in package_files(pkg)), *ROOT.glob("training/*.py")])


def test_the_walk_covers_every_package_and_finds_the_nodes():
    files = checked_files()
    assert {p.relative_to(SRC).parts[0] for p in files if SRC in p.parents} == set(PACKAGES)
    nodes = {p.name for p in files if p.name.endswith("_node.py")}
    assert {"sim_node.py", "planner_node.py", "reactive_node.py", "arbiter_node.py"} <= nodes
    assert all(
        ros_imports(p)
        for p in files
        if p.name in {"sim_node.py", "planner_node.py", "reactive_node.py", "arbiter_node.py"}
    )


def test_only_node_modules_import_ros():
    offenders = {
        str(p.relative_to(ROOT)): ros_imports(p)
        for p in checked_files()
        if not p.name.endswith("_node.py") and p not in {SRC / m for m in RUNTIME} and ros_imports(p)
    }
    assert not offenders, f"only *_node.py modules and {', '.join(RUNTIME)} may import ROS packages: {offenders}"


@pytest.mark.parametrize("package", PACKAGES)
def test_dependencies_point_one_way(package):
    offenders = []
    for path in package_files(package):
        for line, name in imports(path):
            top = name.split(".")[0]
            if top.startswith("wtp_") and top != package and top != "wtp_msgs" and top not in ALLOWED[package]:
                offenders.append(f"{path.relative_to(SRC)}:{line} imports {name}")
    assert not offenders, f"{package} may import only {sorted(ALLOWED[package]) or 'no other wtp package'}: {offenders}"


def test_no_node_module_imports_another_package_s_node_module():
    offenders = []
    for package in PACKAGES:
        for path in package_files(package):
            if str(path.relative_to(SRC / package)) == COMPOSER:
                continue
            for line, name in imports(path):
                if name.endswith("_node") and name.split(".")[0] != package:
                    offenders.append(f"{path.relative_to(SRC)}:{line} imports {name}")
    assert not offenders, offenders


def declared(package: str) -> set[str]:
    tree = ElementTree.parse(SRC / package / "package.xml")
    tags = ("depend", "exec_depend", "build_depend")
    return {element.text.strip() for tag in tags for element in tree.getroot().iter(tag) if element.text}


@pytest.mark.parametrize("package", PACKAGES)
def test_every_package_xml_declares_what_its_package_imports(package):
    used = set()
    for path in package_files(package):
        for _, name in imports(path):
            top = name.split(".")[0]
            if (top.startswith("wtp_") and top != package) or is_ros_module(name):
                used.add(top)
    assert used <= declared(package), f"{package}/package.xml lacks {sorted(used - declared(package))}"
    unused = {d for d in declared(package) if d.startswith("wtp_") or d in ROS_MODULES} - used
    assert not unused, f"{package}/package.xml declares {sorted(unused)}, which the package does not import"


def test_the_checker_sees_lazy_and_aliased_imports(tmp_path):
    sample = tmp_path / "sample.py"
    sample.write_text(
        "import numpy\n"
        "def f():\n"
        "    import rclpy.node as n\n"
        "    from wtp_msgs.msg import WorldState\n"
        "    from rosidl_runtime_py import convert\n"
        "from . import relative\n"
    )
    assert ros_imports(sample) == ["3: rclpy.node", "4: wtp_msgs.msg", "5: rosidl_runtime_py"]

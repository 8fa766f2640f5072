"""The layering rule of STYLE.md, checked on the source: only ``*_node.py`` modules import ROS.

Walks the AST of every module of ``ros_ws/src/<pkg>/<pkg>/`` and ``training/`` (imports inside
functions included) and needs no ROS installation.
"""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
ROS_MODULES = ("rclpy", "wtp_msgs", "std_msgs", "sensor_msgs", "builtin_interfaces", "rcl_interfaces")
ROS_PREFIXES = ("rosidl",)


def is_ros_module(name: str) -> bool:
    top = name.split(".")[0]
    return top in ROS_MODULES or top.startswith(ROS_PREFIXES)


def ros_imports(path: Path) -> list[str]:
    """``"line: module"`` for every ROS import in ``path``."""
    found = []
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Import):
            names = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names = [node.module]
        else:
            continue
        found += [f"{node.lineno}: {name}" for name in names if is_ros_module(name)]
    return found


def checked_files() -> list[Path]:
    return sorted([*ROOT.glob("ros_ws/src/*/*/*.py"), *ROOT.glob("training/*.py")])


def test_the_walk_covers_every_package_and_finds_the_nodes():
    files = checked_files()
    packages = {p.parent.name for p in files}
    assert {"wtp_sim", "wtp_planner", "wtp_reactive", "wtp_meta", "training"} <= packages
    nodes = {p.name for p in files if p.name.endswith("_node.py")}
    assert {"sim_node.py", "planner_node.py", "reactive_node.py", "arbiter_node.py"} <= nodes
    assert all(ros_imports(p) for p in files if p.name in nodes), "every node should use rclpy"


def test_only_node_modules_import_ros():
    offenders = {
        str(p.relative_to(ROOT)): ros_imports(p)
        for p in checked_files()
        if not p.name.endswith("_node.py") and ros_imports(p)
    }
    assert not offenders, f"only *_node.py modules may import ROS packages: {offenders}"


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

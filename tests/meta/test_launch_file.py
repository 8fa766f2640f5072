"""The YAML launch file for a regular Jazzy install agrees with bringup (launch cannot run here)."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import yaml

from wtp_meta.arbiter.node_config import ArbiterNodeConfig
from wtp_meta.bringup.processes import NODE_MODULES
from wtp_planner.node_config import PlannerNodeConfig
from wtp_reactive.node_config import ReactiveNodeConfig
from wtp_sim.interface import auth
from wtp_sim.node_config import SimNodeConfig

SRC = Path(__file__).resolve().parents[2] / "ros_ws" / "src"
LAUNCH = SRC / "wtp_meta" / "launch" / "wtp.launch.yaml"
CONFIGS = {
    "sim": SimNodeConfig,
    "planner": PlannerNodeConfig,
    "reactive": ReactiveNodeConfig,
    "arbiter": ArbiterNodeConfig,
}
NAMES = {"sim": "wtp_sim", "planner": "wtp_planner", "reactive": "wtp_reactive", "arbiter": "wtp_arbiter"}


def entry_points(package: str) -> dict[str, str]:
    text = (SRC / package / "setup.py").read_text()
    return dict(re.findall(r'"(\w+) = ([\w.]+):main"', text))


def test_the_launch_file_starts_bringup_s_nodes_with_their_parameters_and_key():
    actions = yaml.safe_load(LAUNCH.read_text())["launch"]
    args = {a["arg"]["name"] for a in actions if "arg" in a}
    env = {a["set_env"]["name"]: a["set_env"]["value"] for a in actions if "set_env" in a}
    nodes = [a["node"] for a in actions if "node" in a]
    assert env[auth.KEY_FILE_ENV] == "$(var key_file)" and "key_file" in args
    assert [n["name"] for n in nodes] == [NAMES[role] for role in NODE_MODULES]  # bringup's start order
    for role, node in zip(NODE_MODULES, nodes, strict=True):
        module = NODE_MODULES[role]
        assert node["pkg"] == module.split(".")[0] and entry_points(node["pkg"])[node["exec"]] == module
        fields = {f.name for f in dataclasses.fields(CONFIGS[role])}
        params = {p["name"]: p["value"] for p in node["param"]}
        assert set(params) <= fields, set(params) - fields
        assert not any("key" in name or "token" in name for name in params)  # no key material as a parameter
        for value in params.values():
            for used in re.findall(r"\$\(var (\w+)\)", str(value)):
                assert used in args, used
        assert (node.get("respawn") == "true") == (role != "arbiter")  # the serving nodes respawn
    arbiter = {p["name"] for p in nodes[-1]["param"]}
    assert {"ensemble", "meta_policy", "env"} <= arbiter  # what ArbiterNode requires
    assert "launch/wtp.launch.yaml" in (SRC / "wtp_meta" / "setup.py").read_text()  # installed by the package

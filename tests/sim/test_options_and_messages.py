"""The dataclass-driven options and node parameters, and the record <-> message-field conversion."""

from __future__ import annotations

import argparse
import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from wtp_meta.recording import rosbags_message, typestore
from wtp_sim.interface import messages, options, topics
from wtp_sim.interface.records import DecisionRecord, EpisodeRecord, PlanOutcome, ReactiveOutput, WorldSnapshot


@dataclass(frozen=True)
class Sample:
    """A config of every supported field type."""

    alpha: float = 0.5
    """Planning cost per unit of horizon."""
    horizons: tuple[int, ...] = (2, 4, 6)
    """Plan horizons."""
    name: str = "maze"
    """Environment."""
    on: bool = True
    """A switch."""
    limit: int | None = None
    """Optional limit."""
    folder: Path = Path("results")
    """A folder."""


def test_options_take_defaults_and_help_from_the_dataclass():
    parser = argparse.ArgumentParser()
    options.add_arguments(parser, Sample)
    help_text = parser.format_help()
    assert "Planning cost per unit of horizon. (default: 0.5)" in help_text and "(default: 2,4,6)" in help_text
    parsed = options.from_arguments(Sample, parser.parse_args([]))
    assert parsed == Sample()
    parsed = options.from_arguments(
        Sample, parser.parse_args(["--alpha", "1", "--horizons", "5,10,15", "--on", "false", "--limit", "3"])
    )
    assert parsed == Sample(alpha=1.0, horizons=(5, 10, 15), on=False, limit=3)
    with pytest.raises(SystemExit):
        parser.parse_args(["--horizons", "a,b"])


class FakeNode:
    """What declare_parameters needs of an rclpy node."""

    def __init__(self, overrides):
        self.overrides, self.declared = overrides, {}

    def declare_parameter(self, name, value, descriptor):
        self.declared[name] = (value, descriptor)
        return type("P", (), {"value": self.overrides.get(name, value)})()


@dataclass(frozen=True)
class Descriptor:
    description: str = ""
    dynamic_typing: bool = False
    read_only: bool = False


@dataclass(frozen=True)
class NodeSample:
    """Node parameters (no optional fields)."""

    alpha: float = 0.5
    """Planning cost."""
    horizons: tuple[int, ...] = ()
    """Empty: the env's."""
    episodes: int = 1
    """Episodes."""


def test_node_parameters_are_declared_from_the_dataclass():
    node = FakeNode({"alpha": 1, "horizons": [5, 10, 15]})
    config = options.declare_parameters(node, NodeSample, Descriptor)
    assert config == NodeSample(alpha=1.0, horizons=(5, 10, 15))
    assert node.declared["alpha"] == (0.5, Descriptor("Planning cost.", True, True))  # read-only
    assert node.declared["horizons"][0] == []
    with pytest.raises(ValueError, match="parameter episodes must be int"):
        options.declare_parameters(FakeNode({"episodes": 1.5}), NodeSample, Descriptor)


SNAPSHOT = WorldSnapshot("maze", 3, 7, 2, (7.0, 0.0, 3.0, 4.0), 5.5, -1.0, False, True, True)
PLAN = PlanOutcome((1, 2, 2), 0.0015, nodes_expanded=17, status="horizon")
DECISION = DecisionRecord(3, 1, 2, 4, 0.25, 5.5, -6.0, 0.0015, 3, 17, False, "", (1, 2, 2), "horizon", plan=PLAN)
SUMMARY = EpisodeRecord("maze", 3, 7, 42, -12.5, 9, 3, True, (1, 0, 2, 0), 0)


def every_message_fields():
    image = np.zeros((3, 4, 5), np.float32)
    image[1, 2, 3] = 1.0
    return {
        topics.STATE.msgtype: messages.world_state(SNAPSHOT, 10),
        topics.OBSERVATION.msgtype: messages.observation(3, 2, ["grid"], np.arange(4, dtype=np.float32), 10),
        "sensor_msgs/msg/Image": messages.image(image, 10, "grid"),
        topics.REACTIVE_ACTION.msgtype: messages.reactive_action(ReactiveOutput(2, 0.25), 3, 2, 10),
        topics.DECISION.msgtype: messages.meta_decision(DECISION, 10, 1),
        topics.EPISODE.msgtype: messages.episode_summary(SUMMARY, 10),
        topics.PLAN_REQUEST.msgtype: messages.plan_request("maze", SNAPSHOT.state, 4),
        topics.PLAN_RESPONSE.msgtype: messages.plan_response(PLAN, 1),
    }


@pytest.mark.parametrize("msgtype", list(every_message_fields()))
def test_every_field_dict_holds_exactly_the_message_fields(msgtype):
    fields = every_message_fields()[msgtype]
    message = rosbags_message(msgtype, fields)  # raises if a field is missing or one too many
    store = typestore()
    decoded = store.deserialize_cdr(store.serialize_cdr(message, msgtype), msgtype)
    assert decoded.__msgtype__ == msgtype


def test_records_survive_the_round_trip():
    store = typestore()
    fields = every_message_fields()
    state = rosbags_message(topics.STATE.msgtype, fields[topics.STATE.msgtype])
    assert (
        messages.snapshot(store.deserialize_cdr(store.serialize_cdr(state, topics.STATE.msgtype), topics.STATE.msgtype))
        == SNAPSHOT
    )
    decision = rosbags_message(topics.DECISION.msgtype, fields[topics.DECISION.msgtype])
    assert messages.split_actions(decision.actions, decision.action_dim) == [[1.0], [2.0], [2.0]]
    assert messages.seconds(decision.planning_time) == pytest.approx(0.0015)
    image = rosbags_message("sensor_msgs/msg/Image", fields["sensor_msgs/msg/Image"])
    assert image.encoding == "rgb8" and messages.image_array(image)[1, 2, 3] == 1.0


def test_continuous_actions_are_flattened_with_their_dimension():
    actions = ((0.5, -0.25), (0.0, 1.0))
    assert messages.flatten_actions(actions, 2) == [0.5, -0.25, 0.0, 1.0]
    assert messages.split_actions([0.5, -0.25, 0.0, 1.0], 2) == [[0.5, -0.25], [0.0, 1.0]]
    with pytest.raises(ValueError, match="dimension 3"):
        messages.flatten_actions(actions, 3)
    with pytest.raises(ValueError, match="multiple of action_dim 2"):
        messages.split_actions([1.0, 2.0, 3.0], 2)
    assert messages.reactive_action(ReactiveOutput((0.5, -0.25), 0.1), 0, 0, 0)["action"] == [0.5, -0.25]


def test_the_topic_table_holds_every_name_once():
    names = [t.name for t in topics.FIXED_TOPICS] + [s.name for s in topics.SERVICES]
    assert len(names) == len(set(names))
    assert topics.topic("/wtp/sim/camera/front") == topics.camera("front")
    with pytest.raises(KeyError, match="not part of the graph"):
        topics.topic("/wtp/nope")
    assert topics.STATE.qos.rclpy_kwargs() == {"history": 1, "depth": 100, "reliability": 1, "durability": 1}
    assert dataclasses.replace(topics.DECISION.qos).rclpy_kwargs()["durability"] == 2


def test_the_decoders_invert_the_encoders_and_refuse_what_an_env_cannot_take():
    from types import SimpleNamespace

    from wtp_sim import make_env

    env = make_env("maze")

    def as_message(fields):
        return SimpleNamespace(**{k: SimpleNamespace(**v) if isinstance(v, dict) else v for k, v in fields.items()})

    output = messages.reactive_output(
        as_message(messages.reactive_action(ReactiveOutput(2, 0.25), 3, 2, 10)), env.decode_actions, 1
    )
    assert output == ReactiveOutput(2, 0.25)
    for action, uncertainty in (([9.0], 0.1), ([1.0], float("nan")), ([1.0, 2.0], 0.1)):
        fields = messages.reactive_action(ReactiveOutput(1, 0.1), 3, 2, 10)
        bad = as_message({**fields, "action": action, "uncertainty": uncertainty})
        with pytest.raises(ValueError):
            messages.reactive_output(bad, env.decode_actions, 1)
    outcome = messages.plan_outcome(as_message(messages.plan_response(PLAN, 1)), env.decode_actions, 0.002)
    assert outcome.actions == PLAN.actions and outcome.status == PLAN.status and outcome.round_trip_s == 0.002
    assert outcome.planning_time_s == pytest.approx(PLAN.planning_time_s, abs=1e-9)
    refused = messages.plan_outcome(
        as_message(messages.plan_response(PlanOutcome((), 0.0, searched=False, message="no"), 1)),
        env.decode_actions,
        0.5,
    )
    assert not refused.searched and refused.planning_time_s == 0.5 and refused.message == "no"

"""Episode bags without ROS: write-then-read, schemas and metadata, crash safety, offline recording, replay."""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from ruamel.yaml import YAML

from training.artefacts import bags_dir, ensemble_path, run_dir
from training.config import ExperimentConfig
from training.evaluation import evaluate
from training.pipeline import ensure_recordings, make_meta_env
from wtp_meta.arbiter import episode_seed, save_meta_policy
from wtp_meta.atomic import write_json
from wtp_meta.mdp import MetaConfig, MetaEnv
from wtp_meta.recording import (
    EpisodeBag,
    EpisodeRecorder,
    RecordingError,
    episode_bag_path,
    find_bags,
    find_partial_bags,
    interface_files,
    record_episodes,
    rosbags_message,
    typestore,
)
from wtp_meta.recording.bag import STAGING_DIR
from wtp_meta.replay import check as replay
from wtp_reactive import EnsembleNet, ReactiveEnsemble, save_ensemble, spec_for
from wtp_sim import EnvConfig, make_env
from wtp_sim.interface import messages, topics
from wtp_sim.interface.records import DecisionRecord, EpisodeRecord, PlanOutcome, ReactiveOutput, WorldSnapshot

ROOT = Path(__file__).resolve().parents[2]
T = typestore().types
OPTION_CYCLE = (0, 1, 0, 2, 3)


def tiny_net(world, seed: int = 0) -> EnsembleNet:
    torch.manual_seed(seed)
    spec = spec_for(world.observation_shapes(), world.action_space, members=2)
    return EnsembleNet(dataclasses.replace(spec, hidden=16))


def tiny_meta_env(name: str, max_steps: int = 40) -> MetaEnv:
    world = make_env(name, EnvConfig(max_steps=max_steps))
    return MetaEnv(world, ReactiveEnsemble(tiny_net(world)), MetaConfig.for_env(name))


def cycling_choice():
    options = itertools.cycle(OPTION_CYCLE)
    return lambda obs: next(options)


def read_all(bag: Path) -> dict[str, list[tuple[int, object]]]:
    """Every message of a bag by topic, decoded with nothing but the bag's own schemas."""
    out: dict[str, list[tuple[int, object]]] = {}
    with AnyReader([bag]) as reader:
        for connection, stamp, raw in reader.messages():
            out.setdefault(connection.topic, []).append((stamp, reader.deserialize(raw, connection.msgtype)))
    return out


def sample_messages(stamp: int) -> dict[str, object]:
    """One message per recorded topic, with non-default values, built by wtp_sim.interface.messages."""
    plan = PlanOutcome((0, 1, 1, 3), 0.0015, nodes_expanded=17, status="horizon")
    decision = DecisionRecord(3, 1, 2, 4, 0.25, 5.5, -6.0, 0.0015, 4, 17, False, "", (0, 1, 1, 3), "horizon", plan=plan)
    summary = EpisodeRecord("maze", 3, 7, 42, -12.5, 9, 3, True, (1, 0, 2, 0), 0)
    snapshot = WorldSnapshot("maze", 3, 7, 2, (7.0, 0.0, 3.0, 4.0), 5.5, -1.0, False, True, True)
    image = np.zeros((3, 11, 11), np.float32)
    image[0, 2, 3] = 1.0
    fields = {
        topics.STATE.name: messages.world_state(snapshot, stamp),
        topics.OBSERVATION.name: messages.observation(3, 2, ["grid"], None, stamp),
        topics.camera("grid").name: messages.image(image, stamp, "grid"),
        topics.REACTIVE_ACTION.name: messages.reactive_action(ReactiveOutput(2, 0.25), 3, 2, stamp),
        topics.DECISION.name: messages.meta_decision(decision, stamp, 1),
        topics.EPISODE.name: messages.episode_summary(summary, stamp),
        topics.PLAN_REQUEST.name: messages.plan_request("maze", snapshot.state, 4),
        topics.PLAN_RESPONSE.name: messages.plan_response(plan, 1),
    }
    return {topic: rosbags_message(topics.topic(topic).msgtype, f) for topic, f in fields.items()}


RECORDED = {topic: topics.topic(topic).msgtype for topic in sample_messages(0)}


def same(a, b) -> bool:
    """Field-wise equality of two rosbags messages (numpy arrays compared by value)."""
    if hasattr(a, "__msgtype__"):
        return a.__msgtype__ == b.__msgtype__ and all(
            same(getattr(a, f), getattr(b, f)) for f in a.__dataclass_fields__ if f != "__msgtype__"
        )
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    return a == b


# -- interfaces and the bag format ----------------------------------------------------------------


def test_interfaces_come_from_the_source_tree_without_an_ament_index(monkeypatch):
    monkeypatch.delenv("AMENT_PREFIX_PATH", raising=False)
    files = interface_files()
    assert set(files) >= {"wtp_msgs/msg/WorldState", "wtp_msgs/msg/MetaDecision", "wtp_msgs/srv/Plan"}
    assert all(ROOT / "ros_ws" / "src" / "wtp_msgs" in path.parents for path in files.values())


def test_interfaces_come_from_the_ament_index_when_one_is_installed(monkeypatch, tmp_path):
    prefix = tmp_path / "install"
    marker = prefix / "share" / "ament_index" / "resource_index" / "rosidl_interfaces" / "wtp_msgs"
    marker.parent.mkdir(parents=True)
    marker.write_text("msg/WorldState.idl\nmsg/WorldState.msg\nsrv/Plan.srv\n")
    for entry in ("msg/WorldState.msg", "srv/Plan.srv"):
        (prefix / "share" / "wtp_msgs" / entry).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(ROOT / "ros_ws" / "src" / "wtp_msgs" / entry, prefix / "share" / "wtp_msgs" / entry)
    monkeypatch.setenv("AMENT_PREFIX_PATH", os.pathsep.join([str(tmp_path / "elsewhere"), str(prefix)]))
    assert interface_files() == {
        "wtp_msgs/msg/WorldState": prefix / "share" / "wtp_msgs" / "msg" / "WorldState.msg",
        "wtp_msgs/srv/Plan": prefix / "share" / "wtp_msgs" / "srv" / "Plan.srv",
    }


def test_typestore_has_every_message_and_service_part():
    for name in ("WorldState", "ReactiveAction", "MetaDecision", "EpisodeSummary"):
        assert f"wtp_msgs/msg/{name}" in T
    for name in ("Plan", "ResetSim", "StepSim"):
        assert f"wtp_msgs/srv/{name}_Request" in T and f"wtp_msgs/srv/{name}_Response" in T
    # A relative field type inside a service resolves to the package's message, as in ROS.
    fields = dict(typestore().fielddefs["wtp_msgs/srv/ResetSim_Response"][1])
    assert fields["state"][1] == "wtp_msgs/msg/WorldState"
    assert T["wtp_msgs/msg/MetaDecision"].LONG == 3


def test_write_then_read_every_topic_with_no_type_registered(tmp_path):
    path = episode_bag_path(tmp_path, "maze", 3)
    messages = sample_messages(stamp=1_234_567_890)
    with EpisodeBag(path, custom_data={"wtp.clock": "test"}) as bag:
        for i, (topic, message) in enumerate(messages.items()):
            bag.write_message(topic, message, 1_234_567_890 + i)
    assert path.name == "maze_episode_00003" and sorted(p.name for p in path.iterdir()) == [
        "maze_episode_00003.mcap",
        "metadata.yaml",
    ]
    assert not (tmp_path / STAGING_DIR).exists()
    read = read_all(path)
    assert set(read) == set(RECORDED)
    for i, (topic, message) in enumerate(messages.items()):
        [(stamp, decoded)] = read[topic]
        assert stamp == 1_234_567_890 + i
        assert same(decoded, message), topic


def test_bag_is_rosbag2_mcap_with_schemas_qos_and_metadata(tmp_path):
    path = episode_bag_path(tmp_path, "maze", 0)
    with EpisodeBag(path, custom_data={"wtp.clock": "test"}) as bag:
        for topic, message in sample_messages(stamp=10).items():
            bag.write_message(topic, message, 10)
    info = YAML(typ="safe").load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["version"] == 9 and info["storage_identifier"] == "mcap"
    assert info["relative_file_paths"] == [f"{path.name}.mcap"] and info["message_count"] == len(RECORDED)
    assert info["custom_data"] == {"wtp.clock": "test"}
    entries = {t["topic_metadata"]["name"]: t for t in info["topics_with_message_count"]}
    assert set(entries) == set(RECORDED)
    for name, entry in entries.items():
        meta = entry["topic_metadata"]
        assert meta["type"] == RECORDED[name] and meta["serialization_format"] == "cdr"
        assert meta["type_description_hash"] == typestore().hash_rihs01(RECORDED[name])
        [qos] = meta["offered_qos_profiles"]
        table = topics.topic(name).qos  # the QoS the graph's publisher offers
        assert qos["reliability"] == "reliable" and qos["history"] == "keep_last" and qos["depth"] == table.depth
        assert qos["durability"] == ("transient_local" if table.transient_local else "volatile")
    with open(path / f"{path.name}.mcap", "rb") as stream:
        reader = make_reader(stream)
        assert reader.get_header().profile == "ros2"
        summary = reader.get_summary()
        schemas = {s.name: s for s in summary.schemas.values()}
        for channel in summary.channels.values():
            assert channel.message_encoding == "cdr" and b"offered_qos_profiles" in b"".join(
                k.encode() for k in channel.metadata
            )
        assert {m.log_time for _, _, m in reader.iter_messages()} == {10}
    for msgtype in RECORDED.values():
        expected = "ros2idl" if "/srv/" in msgtype else "ros2msg"
        assert schemas[msgtype].encoding == expected
    # Dependencies travel with each schema.
    assert b"MSG: std_msgs/Header" in schemas["wtp_msgs/msg/WorldState"].data
    assert b"MSG: builtin_interfaces/Duration" in schemas["wtp_msgs/msg/MetaDecision"].data
    assert b"IDL: builtin_interfaces/msg/Duration" in schemas["wtp_msgs/srv/Plan_Response"].data


def test_mcap_ros2_decodes_the_message_topics(tmp_path):
    from mcap_ros2.decoder import DecoderFactory

    path = episode_bag_path(tmp_path, "maze", 0)
    with EpisodeBag(path) as bag:
        for topic, message in sample_messages(stamp=10).items():
            bag.write_message(topic, message, 10)
    message_topics = [t for t, ty in RECORDED.items() if "/msg/" in ty]
    with open(path / f"{path.name}.mcap", "rb") as stream:
        reader = make_reader(stream, decoder_factories=[DecoderFactory()])
        decoded = {c.topic: m for _, c, _, m in reader.iter_decoded_messages(topics=message_topics)}
    assert set(decoded) == set(message_topics)
    assert (
        decoded["/wtp/meta/decision"].cost == -6.0 and decoded["/wtp/meta/decision"].planning_time.nanosec == 1_500_000
    )


def test_bag_refuses_bad_input(tmp_path):
    path = episode_bag_path(tmp_path, "maze", 0)
    with EpisodeBag(path) as bag:
        with pytest.raises(RecordingError, match="not recorded"):
            bag.write_raw("/nope", b"", 0)
        with pytest.raises(RecordingError, match="wtp_sim.interface.messages and the interface definition disagree"):
            bag.write_fields("/wtp/episode", {"env": "maze"}, 0)
        with pytest.raises(TypeError, match="WorldState"):
            bag.write_message("/wtp/sim/state", sample_messages(0)["/wtp/episode"], 0)
        with pytest.raises(ValueError, match="stamp_ns"):
            bag.write_message("/wtp/episode", sample_messages(0)["/wtp/episode"], -1)
    bag.close()  # idempotent
    with pytest.raises(RecordingError, match="closed"):
        bag.write_message("/wtp/episode", sample_messages(0)["/wtp/episode"], 0)
    with pytest.raises(RecordingError, match="exists already"):
        EpisodeBag(path)
    with pytest.raises(ValueError, match="episode"):
        episode_bag_path(tmp_path, "maze", -1)


def test_an_exception_inside_the_with_block_discards_the_episode(tmp_path):
    path = episode_bag_path(tmp_path, "maze", 0)
    with pytest.raises(KeyboardInterrupt):
        with EpisodeBag(path) as bag:
            bag.write_message("/wtp/episode", sample_messages(0)["/wtp/episode"], 0)
            raise KeyboardInterrupt
    assert not path.exists() and find_bags(tmp_path) == [] and find_partial_bags(tmp_path) == []


KILLED_WRITER = """
import sys, time
from pathlib import Path
import numpy as np
from wtp_meta.recording import EpisodeBag, episode_bag_path, typestore
T = typestore().types
folder = Path(sys.argv[1])


def state(step):
    header = T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=0, nanosec=step), frame_id="")
    return T["wtp_msgs/msg/WorldState"](
        header=header, env="maze", episode=0, task=1, step=step, state=np.zeros(512), distance_to_goal=1.0,
        reward=-1.0, terminated=False, truncated=False, in_distribution=True, collision=False, deviated=False,
    )


for episode in (0, 1):
    with EpisodeBag(episode_bag_path(folder, "maze", episode)) as bag:
        for step in range(20):
            bag.write_message("/wtp/sim/state", state(step), step * 1000)
bag = EpisodeBag(episode_bag_path(folder, "maze", 2))
for step in range(400):  # 1.6 MB: past rosbags' first 1 MB chunk, so the killed bag holds real data
    bag.write_message("/wtp/sim/state", state(step), step * 1000)
(folder / "ready").write_text("episode 2 in progress")
time.sleep(60)
"""


def test_a_killed_writer_leaves_earlier_bags_readable_and_no_half_bag(tmp_path):
    proc = subprocess.Popen([sys.executable, "-c", KILLED_WRITER, str(tmp_path)], cwd=ROOT)
    try:
        deadline = time.monotonic() + 30
        while not (tmp_path / "ready").exists():
            assert proc.poll() is None, "writer died early"
            assert time.monotonic() < deadline, "writer never got to episode 2"
            time.sleep(0.05)
        proc.send_signal(signal.SIGKILL)
        assert proc.wait(timeout=10) == -signal.SIGKILL
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    finished = [episode_bag_path(tmp_path, "maze", e) for e in (0, 1)]
    assert find_bags(tmp_path) == finished
    assert not episode_bag_path(tmp_path, "maze", 2).exists()
    [partial] = find_partial_bags(tmp_path)
    assert partial.name == "maze_episode_00002" and any(p.stat().st_size > 0 for p in partial.iterdir())
    for bag in finished:
        assert len(read_all(bag)["/wtp/sim/state"]) == 20
    # Replay ignores the unfinished bag in a folder and refuses it by name.
    assert replay.main([str(tmp_path), "--json"]) == 1  # the sample summaries do not match their decisions
    assert replay.main([str(partial)]) == 2
    # The next writer of that episode replaces the leftover.
    with EpisodeBag(episode_bag_path(tmp_path, "maze", 2)) as bag:
        bag.write_message("/wtp/episode", sample_messages(0)["/wtp/episode"], 0)
    assert find_partial_bags(tmp_path) == [] and len(find_bags(tmp_path)) == 3


# -- offline recording ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """Two maze episodes and one doorkey episode recorded from the gym bridge with a cycling choice."""
    folder = tmp_path_factory.mktemp("bags")
    bags = record_episodes(tiny_meta_env("maze"), cycling_choice(), folder / "maze", [11, 12])
    bags += record_episodes(tiny_meta_env("doorkey"), cycling_choice(), folder / "doorkey", [13])
    return bags


def test_recorded_costs_sum_to_the_return_and_every_plan_has_a_planning_time(recorded):
    for bag in recorded:
        read = read_all(bag)
        decisions = [m for _, m in read["/wtp/meta/decision"]]
        [(_, summary)] = read["/wtp/episode"]
        total = 0.0
        for decision in decisions:
            total += decision.cost
        assert total == pytest.approx(summary.episode_return, abs=1e-9)
        plans = [d for d in decisions if d.option != 0]
        assert plans and all(d.planning_time.sec > 0 or d.planning_time.nanosec > 0 for d in plans)
        assert all(d.horizon == 0 and d.planning_time.nanosec == 0 for d in decisions if d.option == 0)
        assert summary.steps == sum(d.steps_executed for d in decisions) and summary.meta_steps == len(decisions)


def test_recorded_topics_and_counts_match_the_episode(recorded):
    for bag in recorded:
        read = read_all(bag)
        [(_, summary)] = read["/wtp/episode"]
        states = [m for _, m in read["/wtp/sim/state"]]
        assert [s.step for s in states] == list(range(summary.steps + 1))  # after the reset and every step
        assert states[-1].terminated == summary.success and (states[-1].truncated or summary.success)
        assert len(read["/wtp/reactive/action"]) == summary.meta_steps  # every decision state
        assert len(read["/wtp/sim/observation"]) == summary.meta_steps
        plans = sum(1 for _, d in read["/wtp/meta/decision"] if d.option != 0)
        assert len(read["/wtp/plan/request"]) == len(read["/wtp/plan/response"]) == plans
        decisions = [d for _, d in read["/wtp/meta/decision"]]
        assert [a for d in decisions for a in d.actions] == [float(a) for a in summary_actions(bag)]
        if summary.env == "maze":
            [(_, image)] = read["/wtp/sim/camera/grid"][:1]
            assert len(read["/wtp/sim/camera/grid"]) == summary.meta_steps
            assert (image.height, image.width, image.encoding) == (11, 11, "rgb8")
            [(_, observation)] = read["/wtp/sim/observation"][:1]
            assert list(observation.cameras) == ["grid"] and len(observation.vector) == 0
        else:
            assert not any(topic.startswith("/wtp/sim/camera/") for topic in read)
        # Synthetic clock: world step i at i * control period (50 ms), messages ordered within it.
        for stamp, state in read["/wtp/sim/state"]:
            assert stamp == state.step * 50_000_000
            assert state.header.stamp.sec * 10**9 + state.header.stamp.nanosec == stamp


def summary_actions(bag: Path) -> list[int]:
    """The world actions of a recorded episode, from its plan responses and reactive outputs."""
    read = read_all(bag)
    return [int(a) for _, d in read["/wtp/meta/decision"] for a in d.actions]


def test_recording_does_not_change_the_episodes(tmp_path):
    plain = evaluate(tiny_meta_env("maze"), cycling_choice(), 2, seed=0)
    recorder = EpisodeRecorder(tiny_meta_env("maze"), tmp_path)
    recorded = evaluate(recorder, cycling_choice(), 2, seed=0)
    recorder.close()
    assert recorded["returns"] == plain["returns"] and len(recorder.recorded) == 2
    returns = [read_all(bag)["/wtp/episode"][0][1].episode_return for bag in recorder.recorded]
    assert returns == pytest.approx(plain["returns"], abs=1e-4)


def test_recorder_records_only_the_first_episodes_and_refuses_to_overwrite(tmp_path):
    recorder = EpisodeRecorder(tiny_meta_env("maze"), tmp_path, episodes=1)
    evaluate(recorder, cycling_choice(), 2, seed=0)
    recorder.close()
    assert find_bags(tmp_path) == [episode_bag_path(tmp_path, "maze", 0)]
    with pytest.raises(RecordingError, match="exists already"):
        evaluate(EpisodeRecorder(tiny_meta_env("maze"), tmp_path), cycling_choice(), 1, seed=0)


# -- replay -----------------------------------------------------------------------------------------


def test_replay_recomputes_the_episode_and_matches_the_summary(recorded, capsys):
    assert replay.main([str(recorded[0]), "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    summary = read_all(recorded[0])["/wtp/episode"][0][1]
    stats = result["recomputed"]
    assert result["problems"] == []
    assert stats["episode_return"] == pytest.approx(summary.episode_return)
    assert stats["steps"] == summary.steps and stats["option_counts"] == [int(c) for c in summary.option_counts]
    pt = stats["planning_time_ms"]
    assert pt["plans"] > 0 and 0 < pt["p50"] <= pt["max"] and pt["mean"] > 0
    assert replay.main([str(recorded[0].parent)]) == 0
    assert "summary check: OK" in capsys.readouterr().out


def test_replay_reports_a_summary_that_disagrees_with_the_decisions(tmp_path, capsys):
    path = episode_bag_path(tmp_path, "maze", 0)
    with EpisodeBag(path) as bag:
        messages = sample_messages(0)
        bag.write_message("/wtp/meta/decision", messages["/wtp/meta/decision"], 0)  # cost -6, 4 steps
        bag.write_message("/wtp/episode", messages["/wtp/episode"], 1)  # return -12.5, 9 steps
    assert replay.main([str(path)]) == 1
    captured = capsys.readouterr()
    assert "MISMATCH" in captured.out and "episode_return is -12.5" in captured.out
    assert captured.err.startswith("error: recorded EpisodeSummary disagrees")


def test_replay_rejects_bad_input_with_one_line_and_status_2(recorded, tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "file.txt").write_text("hello")
    corrupt = tmp_path / "corrupt"
    shutil.copytree(recorded[0], corrupt)
    mcap_file = next(corrupt.glob("*.mcap"))
    mcap_file.write_bytes(mcap_file.read_bytes()[:200])
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "metadata.yaml").write_text(": not yaml [")
    partial = tmp_path / STAGING_DIR / "maze_episode_00000"
    partial.mkdir(parents=True)
    cases = {
        tmp_path / "missing": "no such bag",
        tmp_path / "empty": "not a rosbag2 bag",
        tmp_path / "file.txt": "not a rosbag2 bag",
        corrupt: "corrupt or unreadable",
        garbage: "corrupt or unreadable",
        partial: "unfinished recording",
    }
    for path, message in cases.items():
        assert replay.main([str(path)]) == 2, path
        err = capsys.readouterr().err.strip()
        assert err.startswith("error: ") and message in err and "\n" not in err, err
    assert replay.main([str(recorded[0]), "--rate", "0"]) == 2


def test_bags_carry_chunk_crcs_and_replay_refuses_a_flipped_byte_or_a_changed_count(recorded, tmp_path, capsys):
    from mcap.reader import make_reader
    from mcap.records import Chunk
    from mcap.stream_reader import StreamReader

    bag = recorded[0]
    mcap_file = next(bag.glob("*.mcap"))
    with open(mcap_file, "rb") as stream:
        chunks = [r for r in StreamReader(stream, emit_chunks=True).records if isinstance(r, Chunk)]
    assert chunks and all(c.uncompressed_crc != 0 for c in chunks)  # computed, not left 0
    with open(mcap_file, "rb") as stream:  # and they hold
        assert sum(1 for _ in make_reader(stream, validate_crcs=True).iter_messages()) > 0

    flipped = tmp_path / "flipped"
    shutil.copytree(bag, flipped)
    data = bytearray(next(flipped.glob("*.mcap")).read_bytes())
    offset = data.find(bytes(chunks[0].data[:16])) + len(chunks[0].data) // 2  # a byte inside the chunk's data
    data[offset] ^= 0x01
    next(flipped.glob("*.mcap")).write_bytes(bytes(data))
    assert replay.main([str(flipped)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and "corrupt or unreadable" in err and "\n" not in err, err

    recount = tmp_path / "recount"
    shutil.copytree(bag, recount)
    meta = recount / "metadata.yaml"
    info = YAML(typ="safe").load(meta.read_text())
    topic = info["rosbag2_bagfile_information"]["topics_with_message_count"][0]
    topic["message_count"] += 1
    info["rosbag2_bagfile_information"]["message_count"] += 1
    with open(meta, "w") as handle:
        YAML(typ="safe").dump(info, handle)
    assert replay.main([str(recount)]) == 2
    err = capsys.readouterr().err.strip()
    assert "metadata.yaml does not match the recording" in err and topic["topic_metadata"]["name"] in err, err
    assert replay.main([str(bag)]) == 0  # the undamaged bag still replays


def test_render_draws_the_trajectory_over_the_start_frame(recorded, tmp_path):
    from PIL import Image

    for bag in (recorded[0], recorded[2]):  # maze, doorkey
        out = tmp_path / f"{bag.name}.png"
        assert replay.main([str(bag), "--render", str(out)]) == 0
        first = read_all(bag)["/wtp/sim/state"][0][1]
        env = make_env(first.env)
        task, variant, state = env.decode_state_vector(first.state)
        frame, _ = env.draw(task, variant, [state])
        with Image.open(out) as png:
            assert png.format == "PNG" and png.size == (2 * frame.shape[1], 2 * frame.shape[0])
            pixels = np.asarray(png.convert("RGB"))
        colours = [[0xEB, 0x82, 0x14], [0x78, 0xAA, 0xE6], [0x28, 0x64, 0xD2], [0x14, 0x28, 0x8C]]
        drawn = [np.all(np.abs(pixels.astype(int) - c) < 30, axis=2).sum() for c in colours]
        assert sum(drawn[1:]) > 50, drawn  # the plan segments are drawn in the plan options' colours


def test_render_of_a_folder_writes_one_png_per_bag(recorded, tmp_path):
    assert replay.main([str(recorded[0].parent), "--render", str(tmp_path / "pngs")]) == 0
    assert sorted(p.name for p in (tmp_path / "pngs").iterdir()) == [f"{b.name}.png" for b in recorded[:2]]


# -- training integration ---------------------------------------------------------------------------


def place_artefacts(out: Path, cfg: ExperimentConfig, seed: int):
    """A seeded untrained ensemble and a PPO meta-policy saved without learning, where reproduce puts them."""
    from stable_baselines3 import PPO

    world = make_env(cfg.env, cfg.env_config())
    net = tiny_net(world, seed)
    save_ensemble(net, ensemble_path(out, cfg, seed))
    write_json(ensemble_path(out, cfg, seed).with_suffix(".json"), {"seed": seed})
    model = PPO("MlpPolicy", make_meta_env(cfg, ReactiveEnsemble(net)), seed=seed, device="cpu", n_steps=64)
    folder = run_dir(out, cfg, seed)
    folder.mkdir(parents=True)
    save_meta_policy(model.policy, folder / "meta_policy.pt")
    write_json(folder / "config.json", {"config": cfg.to_dict(), "seed": seed, "ensemble": cfg.ensemble_tag(seed)})
    # Its training record: without one the pipeline counts the policy as untrained and trains it anew.
    write_json(folder / "train.json", {"seed": seed, "timesteps": 0, "placed_by": "tests/meta/test_recording.py"})
    return folder / "meta_policy.pt", ensemble_path(out, cfg, seed)


def test_reproduce_recordings_land_under_bags_and_resume(tmp_path):
    cfg = ExperimentConfig(env="maze", episodes=2)
    place_artefacts(tmp_path, cfg, seed=0)
    bags = ensure_recordings(tmp_path, cfg, 0, 2)
    folder = bags_dir(tmp_path, cfg, 0)
    assert folder == tmp_path / "maze" / "bags" / cfg.run_tag() / "seed_0"
    assert bags == find_bags(folder) == [episode_bag_path(folder, "maze", e) for e in (0, 1)]
    info = YAML(typ="safe").load((bags[1] / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["custom_data"]["wtp.reset_seed"] == str(episode_seed(0, 1))
    mtime = bags[0].stat().st_mtime_ns
    shutil.rmtree(bags[1])
    assert ensure_recordings(tmp_path, cfg, 0, 2) == bags and bags[0].stat().st_mtime_ns == mtime
    assert bags[1].exists() and replay.main([str(folder)]) == 0


def test_evaluate_command_records_the_meta_policy_episodes(tmp_path, capsys):
    from training.__main__ import main

    cfg = ExperimentConfig(env="maze", episodes=2)
    model, ensemble = place_artefacts(tmp_path / "art", cfg, seed=0)
    argv = ["evaluate", "--env", "maze", "--meta-policy", str(model), "--ensemble", str(ensemble), "--episodes", "2"]
    assert main([*argv, "--record", str(tmp_path / "rec")]) == 0
    assert [b.name for b in find_bags(tmp_path / "rec")] == ["maze_episode_00000", "maze_episode_00001"]
    assert "meta" in json.loads(capsys.readouterr().out)
    assert main([*argv, "--record", str(tmp_path / "rec")]) == 2  # never overwrites
    assert "exists already" in capsys.readouterr().err

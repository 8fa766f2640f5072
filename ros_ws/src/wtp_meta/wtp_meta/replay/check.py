"""Replay recorded episodes: ``python -m wtp_meta.replay BAG_OR_FOLDER [--render out.png] [--json]``.

For every finished bag (one directory, or every bag below a folder; unfinished ones in hidden
``.partial`` folders are skipped):

(a) the episode is recomputed from its ``MetaDecision`` messages (return = sum of ``cost``,
    world steps, meta-steps, options used, fallbacks, planning-time mean / p50 / max; in a moving
    world the steps its ``WorldState`` messages flag as blocked by a mover; the searches the arbiter
    cancelled, plan status ``cancelled``) and
    checked against the recorded ``EpisodeSummary``. A disagreement, a missing summary or a
    non-fallback planning decision without a positive ``planning_time`` ends with exit status 1.
(b) ``--render out.png`` draws the trajectory over the env's start frame (:mod:`wtp_meta.replay.render`:
    the env's ``draw`` gives the frame and the agent's position for every recorded state; each
    world step is a segment coloured by the option that took it). With a folder, ``out.png`` names
    a directory that gets one ``<bag>.png`` per bag.
(c) ``--republish`` publishes the bags' messages again (raw CDR, original relative timing scaled
    by ``--rate``) through :mod:`wtp_meta.replay.republish_node`; this one needs the ROS 2 environment.

Exit status: 0 all checks pass, 1 a check failed, 2 bad input (missing path, not a bag, an
unfinished bag, a corrupt file), 130 interrupted. Only ``--republish`` imports rclpy.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from wtp_meta.recording import find_bags, find_partial_bags, is_partial
from wtp_meta.replay.render import render_png, write_png
from wtp_sim.interface import topics
from wtp_sim.interface.messages import seconds
from wtp_sim.interface.records import OPTIONS

log = logging.getLogger(__name__)

RETURN_TOLERANCE = 1e-6
"""Largest accepted |sum of costs - episode_return|: both are sums of the same rewards."""


class BagError(ValueError):
    """A path that is not a finished, readable bag (exit status 2)."""


# -- reading ------------------------------------------------------------------------------------


@dataclass
class RecordedEpisode:
    """What replay needs of one bag. Messages are rosbags message objects, in bag time order."""

    path: Path
    topic_counts: dict[str, int]
    custom_data: dict[str, str]
    world_states: list[Any] = field(default_factory=list)
    decisions: list[Any] = field(default_factory=list)
    summary: Any | None = None
    duration_ns: int = 0


def read_episode(path: Path) -> RecordedEpisode:
    """Read one bag directory (only the topics replay uses are decoded).

    Raises:
        BagError: the path is missing, unfinished, not a rosbag2 bag, or cannot be decoded.
    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    if path.is_file() and path.suffix == ".mcap":
        path = path.parent
    if is_partial(path):
        raise BagError(f"{path} is an unfinished recording (its writer never closed it); it is ignored")
    if not path.exists():
        raise BagError(f"no such bag or folder: {path}")
    if not (path / "metadata.yaml").is_file():
        raise BagError(f"{path} is not a rosbag2 bag (no metadata.yaml)")
    wanted = {topics.STATE.name, topics.DECISION.name, topics.EPISODE.name}
    try:
        verify_bag(path)
        with AnyReader([path]) as reader:
            episode = RecordedEpisode(
                path=path,
                topic_counts={topic: info.msgcount for topic, info in sorted(reader.topics.items())},
                custom_data=_custom_data(path),
                duration_ns=reader.duration,
            )
            connections = [c for c in reader.connections if c.topic in wanted]
            for connection, _, raw in reader.messages(connections=connections):
                message = reader.deserialize(raw, connection.msgtype)
                if connection.topic == topics.STATE.name:
                    episode.world_states.append(message)
                elif connection.topic == topics.DECISION.name:
                    episode.decisions.append(message)
                else:
                    episode.summary = message
    except BagError:
        raise
    except Exception as exc:  # rosbags raises several unrelated types for damaged files
        raise BagError(f"{path} is corrupt or unreadable ({type(exc).__name__}: {exc})") from None
    return episode


def verify_bag(path: Path) -> None:
    """Check a bag's integrity: every chunk's CRC-32 and the data section's (where the writer stored
    them: bags recorded before CRCs were added have 0, which means unchecked), and the message counts
    of ``metadata.yaml`` (total and per topic) against the messages actually in the file.

    Raises:
        BagError: a CRC does not match, a chunk cannot be read, or a count differs.
    """
    from mcap.reader import make_reader
    from ruamel.yaml import YAML

    info = YAML(typ="safe").load((path / "metadata.yaml").read_text()).get("rosbag2_bagfile_information", {})
    counted: Counter[str] = Counter()
    files = [path / f for f in info.get("relative_file_paths", [])] or sorted(path.glob("*.mcap"))
    for file in files:
        try:
            with open(file, "rb") as stream:
                reader = make_reader(stream, validate_crcs=True)
                for _, channel, _ in reader.iter_messages(log_time_order=False):
                    counted[channel.topic] += 1
        except Exception as exc:  # the mcap reader raises several types for a damaged file
            raise BagError(f"{file} is corrupt or unreadable ({type(exc).__name__}: {exc})") from None
    recorded = {
        str(t["topic_metadata"]["name"]): int(t["message_count"]) for t in info.get("topics_with_message_count", [])
    }
    differing = [
        f"{t} {recorded.get(t, 0)} in metadata.yaml, {counted.get(t, 0)} in the file"
        for t in sorted(set(recorded) | set(counted))
        if recorded.get(t, 0) != counted.get(t, 0)
    ]
    if int(info.get("message_count", sum(counted.values()))) != sum(counted.values()):
        differing.append(
            f"message_count {info.get('message_count')} in metadata.yaml, {sum(counted.values())} in the file"
        )
    if differing:
        raise BagError(f"{path}: metadata.yaml does not match the recording ({'; '.join(differing)})")


def _custom_data(bag: Path) -> dict[str, str]:
    from ruamel.yaml import YAML  # rosbags' own YAML library

    info = YAML(typ="safe").load((bag / "metadata.yaml").read_text()).get("rosbag2_bagfile_information", {})
    return {str(k): str(v) for k, v in (info.get("custom_data") or {}).items()}


def bags_from(path: Path) -> list[Path]:
    """The finished bags named by a command-line path (a bag, its .mcap file, or a folder of bags)."""
    path = Path(path)
    if is_partial(path):
        raise BagError(f"{path} is an unfinished recording (its writer never closed it); it is ignored")
    if not path.exists():
        raise BagError(f"no such bag or folder: {path}")
    if path.is_file():
        if path.suffix == ".mcap" and (path.parent / "metadata.yaml").is_file():
            return [path.parent]
        raise BagError(f"{path} is not a rosbag2 bag directory")
    bags = find_bags(path)
    if not bags:
        partial = find_partial_bags(path)
        hint = f" ({len(partial)} unfinished recording(s) in .partial folders are ignored)" if partial else ""
        raise BagError(f"{path} is not a rosbag2 bag and holds no finished bags{hint}")
    return bags


# -- recomputation ------------------------------------------------------------------------------


def recompute(episode: RecordedEpisode) -> dict[str, Any]:
    """The episode's statistics recomputed from its MetaDecision messages."""
    decisions = episode.decisions
    episode_return = 0.0
    for decision in decisions:  # the bridge's order of summation
        episode_return += decision.cost
    counts = [0] * len(OPTIONS)
    for decision in decisions:
        if not _continued(decision):  # a running plan's next step (interruptible plans): no choice of an option
            counts[decision.option] += 1
    plans = [d for d in decisions if d.option != 0 and not _continued(d)]
    times_ms = np.array([seconds(d.planning_time) * 1e3 for d in plans], dtype=np.float64)
    return {
        "episode_return": episode_return,
        "steps": int(sum(d.steps_executed for d in decisions)),
        "meta_steps": len(decisions),
        "option_counts": counts,
        "fallbacks": int(sum(bool(d.fallback) for d in decisions)),
        "collisions": _collisions(episode.world_states),
        "cancellations": int(sum(str(d.plan_status) == "cancelled" for d in decisions)),
        "continues": int(sum(_continued(d) for d in decisions)),
        "interruptions": int(sum(bool(getattr(d, "interrupted", False)) for d in decisions)),
        "planning_time_ms": {
            "plans": len(plans),
            "mean": float(times_ms.mean()) if len(plans) else None,
            "p50": float(np.median(times_ms)) if len(plans) else None,
            "max": float(times_ms.max()) if len(plans) else None,
        },
    }


def check(episode: RecordedEpisode, stats: dict[str, Any]) -> list[str]:
    """Disagreements between the recomputed statistics and the recording (empty: consistent)."""
    summary = episode.summary
    if summary is None:
        return ["no EpisodeSummary in the bag (the episode did not finish)"]
    problems = []
    if not math.isclose(stats["episode_return"], summary.episode_return, rel_tol=0.0, abs_tol=RETURN_TOLERANCE):
        problems.append(
            f"sum of MetaDecision.cost is {stats['episode_return']:.6f} but "
            f"EpisodeSummary.episode_return is {summary.episode_return:.6f}"
        )
    for name in ("steps", "meta_steps", "fallbacks", "continues", "interruptions"):
        if stats[name] != int(getattr(summary, name, 0)):
            problems.append(
                f"{name}: decisions give {stats[name]}, EpisodeSummary says {int(getattr(summary, name, 0))}"
            )
    recorded_counts = [int(c) for c in summary.option_counts]
    if stats["option_counts"] != recorded_counts:
        problems.append(
            f"option_counts: decisions give {stats['option_counts']}, EpisodeSummary says {recorded_counts}"
        )
    meta_steps = [int(d.meta_step) for d in episode.decisions]
    if meta_steps != list(range(len(meta_steps))):
        problems.append(f"MetaDecision.meta_step is not 0, 1, 2, ...: {meta_steps[:10]}")
    # A fallback for an unreachable planner has no measured search; every other plan has one.
    unmeasured = [
        int(d.meta_step)
        for d in episode.decisions
        if d.option != 0 and not d.fallback and not _continued(d) and seconds(d.planning_time) <= 0.0
    ]
    if unmeasured:
        problems.append(f"planning decisions without a positive planning_time at meta-steps {unmeasured[:10]}")
    recorded_actions = sum(len(d.actions) for d in episode.decisions)
    expected_actions = sum(int(d.steps_executed) * int(d.action_dim) for d in episode.decisions)
    if recorded_actions != expected_actions:
        problems.append(
            f"MetaDecision.actions hold {recorded_actions} values, steps_executed * action_dim say {expected_actions}"
        )
    if stats["collisions"] != int(getattr(summary, "collisions", 0)):
        problems.append(
            f"collisions: the WorldState messages flag {stats['collisions']} steps blocked by a moving obstacle, "
            f"EpisodeSummary says {int(getattr(summary, 'collisions', 0))}"
        )
    if stats["cancellations"] != int(getattr(summary, "cancellations", 0)):
        problems.append(
            f"cancellations: the decisions show {stats['cancellations']} cancelled searches, "
            f"EpisodeSummary says {int(getattr(summary, 'cancellations', 0))}"
        )
    if not getattr(summary, "complete", True):
        problems.append(f"the episode is incomplete: {summary.invalid_reason or 'a node of the graph was lost'}")
    if episode.world_states and int(episode.world_states[-1].step) != int(summary.steps):
        problems.append(
            f"the last WorldState is step {int(episode.world_states[-1].step)}, EpisodeSummary says {int(summary.steps)}"
        )
    return problems


def _continued(decision: Any) -> bool:
    """Whether a MetaDecision continued a running plan (bags from before interruptible plans have no field)."""
    return bool(getattr(decision, "continued", False))


def _collisions(world_states: list[Any]) -> int:
    """Steps whose WorldState says a moving obstacle blocked them (one state per step: the last one wins)."""
    flags = {int(ws.step): bool(getattr(ws, "collision", False)) for ws in world_states}
    return sum(flags.values())


# -- command line -------------------------------------------------------------------------------


def _format(episode: RecordedEpisode, stats: dict[str, Any], problems: list[str]) -> str:
    summary = episode.summary
    head = f"{episode.path}"
    if summary is not None:
        head += f": {summary.env} episode {summary.episode} task {summary.task}"
        head += f", {'success' if summary.success else 'no success'}"
    if "wtp.clock" in episode.custom_data:
        head += f" [clock {episode.custom_data['wtp.clock']}]"
    topics = ", ".join(f"{topic} {count}" for topic, count in episode.topic_counts.items())
    options = ", ".join(f"{name} {n}" for name, n in zip(OPTIONS, stats["option_counts"], strict=True))
    pt = stats["planning_time_ms"]
    planning = (
        f"planning time over {pt['plans']} plans: mean {pt['mean']:.3f} ms, p50 {pt['p50']:.3f} ms, max {pt['max']:.3f} ms"
        if pt["plans"]
        else "no planning decisions"
    )
    verdict = "summary check: OK" if not problems else "summary check: MISMATCH\n    " + "\n    ".join(problems)
    return (
        f"{head}\n"
        f"  topics: {topics}\n"
        f"  recomputed: return {stats['episode_return']:.4f}, {stats['steps']} world steps, "
        f"{stats['meta_steps']} meta-steps, {stats['fallbacks']} fallbacks"
        f"{', ' + str(stats['collisions']) + ' collisions' if stats['collisions'] else ''}\n"
        f"  options: {options}\n"
        f"  {planning}\n"
        f"  {verdict}"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="replay", description="Recompute, check, render or republish recorded episodes (rosbag2 MCAP bags)."
    )
    parser.add_argument("bag", type=Path, help="a bag directory, its .mcap file, or a folder of bags")
    parser.add_argument("--render", type=Path, metavar="PNG", help="draw the trajectory (a folder: PNG is a directory)")
    parser.add_argument("--json", action="store_true", help="print the results as JSON")
    parser.add_argument("--republish", action="store_true", help="publish the bags' topics again (needs ROS 2)")
    parser.add_argument("--rate", type=float, default=1.0, help="--republish speed factor (> 0; 2 = twice as fast)")
    parser.add_argument(
        "--wait-subscribers",
        type=float,
        default=0.0,
        metavar="SEC",
        help="--republish: wait up to SEC seconds for a subscriber on every topic first",
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(name)s: %(message)s")
    args = build_parser().parse_args(argv)
    try:
        if not (args.rate > 0 and math.isfinite(args.rate)):
            raise BagError(f"--rate must be a positive number, got {args.rate}")
        bags = bags_from(args.bag)
        results, failed = [], False
        for bag in bags:
            episode = read_episode(bag)
            stats = recompute(episode)
            problems = check(episode, stats)
            failed |= bool(problems)
            result = {"bag": str(bag), "topics": episode.topic_counts, "recomputed": stats, "problems": problems}
            if args.render is not None:
                if not episode.world_states:
                    raise BagError(f"{bag} holds no WorldState messages: nothing to render")
                target = args.render if len(bags) == 1 else args.render / f"{bag.name}.png"
                dynamics = episode.custom_data.get("wtp.dynamics", "static")  # bags before moving worlds: static
                write_png(target, render_png(episode.world_states, episode.decisions, bag.name, dynamics))
                result["render"] = str(target)
            results.append(result)
            if not args.json:
                print(_format(episode, stats, problems))
                if "render" in result:
                    print(f"  wrote {result['render']}")
        if args.json:
            print(json.dumps(results[0] if len(results) == 1 else results, indent=2))
        elif len(bags) > 1:
            print(f"{len(bags)} bags, {sum(bool(r['problems']) for r in results)} with mismatches")
        if args.republish:
            try:
                from wtp_meta.replay.republish_node import republish_main
            except ImportError as exc:
                raise BagError(f"--republish needs ROS 2 (rclpy): run it via scripts/ros_env.sh ({exc})") from None
            republish_main(bags, args.rate, args.wait_subscribers)
        if failed:
            print("error: recorded EpisodeSummary disagrees with the decisions (see MISMATCH above)", file=sys.stderr)
            return 1
    except (BagError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""What ``arbiter_node`` counts while it runs, and the status it reports on ``/diagnostics`` (ROS-free).

Incoming messages ignored as invalid or foreign, messages refused as forged or replayed (per
node), whether the planner is lost, and the episodes finished with their fallbacks. The first
message ignored and the first refused are logged, later ones only counted; the planner's loss and
its return are logged once each.
"""

from __future__ import annotations

from typing import Any, Protocol

from wtp_sim.interface.records import EpisodeRecord


class Logger(Protocol):
    """The two levels the status logs at (the node's logger has them)."""

    def info(self, message: str) -> Any: ...

    def warning(self, message: str) -> Any: ...


class ArbiterStatus:
    """The arbiter node's counts and planner state.

    Args:
        episodes: episodes the run is to finish (reported beside those finished).
        logger: where the first ignored and refused message and the planner's loss and return are logged.
    """

    def __init__(self, episodes: int, logger: Logger) -> None:
        self.episodes = episodes
        self.logger = logger
        self.ignored_messages = 0
        """Incoming messages that were invalid or foreign (counted; the first one is logged)."""
        self.refused = {"sim": 0, "planner": 0, "reactive": 0, "arbiter": 0}
        """Forged or replayed messages refused, per node (the others' as their last answer said)."""
        self.planner_lost = False
        """True after a plan request went unanswered, until the planner answers again."""
        self.episodes_done = 0
        self.fallbacks = 0

    def diagnostics(self) -> tuple[int, str, dict]:
        """``(level, message, values)`` for ``/diagnostics``: a warning while the planner is lost or after a refusal."""
        values = {
            "episodes finished": self.episodes_done,
            "of": self.episodes,
            "fallbacks": self.fallbacks,
            "planner lost": self.planner_lost,
            "messages ignored as invalid or foreign": self.ignored_messages,
            **{f"refused by {node}": count for node, count in self.refused.items()},
        }
        level = 1 if self.planner_lost or any(self.refused.values()) else 0
        return level, "planner lost: falling back" if self.planner_lost else "running", values

    def episode_finished(self, record: EpisodeRecord) -> None:
        self.episodes_done += 1
        self.fallbacks += record.fallbacks

    def ignore(self, what: str) -> None:
        """Count an invalid or foreign incoming message (``what`` names it in the log)."""
        self.ignored_messages += 1
        if self.ignored_messages == 1:
            self.logger.warning(f"ignoring {what} (further ignored messages are only counted)")

    def refuse(self, reason: str, what: str, refused_total: int) -> None:
        """Note a forged or replayed message the arbiter refused; ``refused_total``: its refusals so far."""
        self.refused["arbiter"] = refused_total
        if refused_total == 1:
            self.logger.warning(f"refusing a {reason} {what} (further refusals are only counted)")

    def planner_gone(self, why: str) -> None:
        if not self.planner_lost:
            self.planner_lost = True
            self.logger.warning(
                f"planner lost ({why}): plan decisions fall back to the reactive action until it is back"
            )

    def planner_back(self) -> None:
        if self.planner_lost:
            self.planner_lost = False
            self.logger.info("the planner answers again: plan options are planned again")

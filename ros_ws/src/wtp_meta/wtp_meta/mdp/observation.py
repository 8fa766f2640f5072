"""The meta-observation: what the meta-policy sees at each decision (computed without search).

Newest first, ``history`` entries, zero-padded at the episode start::

    [uncertainty_feature(u), min(distance / distance_scale, 4), one_hot(previous option)]

``u`` is the reactive uncertainty at the current state. Its feature is on a log scale,
``1 + log10(max(u / uncertainty_scale, 1e-6)) / 6`` in [0, 1], where ``uncertainty_scale`` is
the largest uncertainty the ensemble can report (stored in its model file: ``log d`` for d
discrete actions). Ensemble disagreements on familiar states are orders of magnitude below those
on novel states but both are small against the scale (e.g. 0.003 vs 0.14 nats in DoorKey), and a
linear scale would hand PPO a difference of a few hundredths. ``distance`` is the env's
search-free distance feature divided by the env's typical start distance and clipped at 4; the
previous option is a one-hot over the four options (all zero before the first decision). The
ablations drop one component: ``distance``, ``previous_action``, ``uncertainty``, or ``history``
(history = 1).

With interruptible plans (``MetaConfig.interrupt``) the plan monitor's four features follow the
history once: ``[a plan is running, executed / plan length, steps left / horizon, its last
executed step deviated]`` (:meth:`wtp_meta.mdp.interrupt.PlanRunner.monitor`).

With the stall feature (``MetaConfig.stall``; not the paper's method, issue 22) one entry ends the
meta-observation: ``stall_feature(s) = min(log2(1 + s) / STALL_OCTAVES, 1)``, ``s`` the world steps
since the episode's distance feature last reached a new low (0 at the start and whenever it does).
The paper's meta-state is a function of the current state and the last ``history`` decisions, so
in a deterministic world a greedy policy that repeats an option without progress sees the same
meta-state for ever and never leaves (docs/oracle_gap.md, the greedy-stuck episodes); with this
entry the meta-state keeps changing while the episode stalls. The log scale separates a few
steps of a detour from tens of steps of a loop and saturates at ``2**STALL_OCTAVES - 1`` steps.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence

import numpy as np

from wtp_meta.mdp.config import MetaConfig
from wtp_sim.interface.records import OPTIONS

DISTANCE_CLIP = 4.0
UNCERTAINTY_FLOOR = 1e-6
STALL_OCTAVES = 8
"""The stall feature reaches 1 after ``2**8 - 1`` = 255 world steps without a new low of the distance."""
DISTANCE_TOLERANCE = 1e-9
"""A new low must undercut the last one by more than this (float noise of continuous distances is no progress)."""


def uncertainty_feature(uncertainty: float, uncertainty_scale: float) -> float:
    """The log-scaled uncertainty in [0, 1] (module docstring)."""
    ratio = min(max(uncertainty / uncertainty_scale, UNCERTAINTY_FLOOR), 1.0)
    return 1.0 + math.log10(ratio) / -math.log10(UNCERTAINTY_FLOOR)


def stall_feature(stalled_steps: int) -> float:
    """The log-scaled world steps without a new low of the distance, in [0, 1] (module docstring)."""
    return min(math.log2(1 + stalled_steps) / STALL_OCTAVES, 1.0)


class MetaObservationBuilder:
    """Builds the meta-observation from per-decision features (module docstring).

    Shared by the gym bridge and the ROS arbiter, so both see identical meta-states.
    """

    def __init__(self, config: MetaConfig, uncertainty_scale: float, distance_scale: float) -> None:
        self.config = config
        self.uncertainty_scale = uncertainty_scale
        self.distance_scale = distance_scale
        self.size = config.observation_size
        self._history: deque[np.ndarray] = deque(maxlen=config.effective_history)
        self._padding = np.zeros(config.features_per_step, np.float32)
        self._lowest = math.inf
        """The episode's lowest distance feature so far (stall feature)."""
        self._lowest_at = 0
        """The world step at which it was reached."""

    def reset(self) -> None:
        """Forget the history and the episode's lowest distance (episode start)."""
        self._history.clear()
        self._lowest, self._lowest_at = math.inf, 0

    def stalled_steps(self, distance: float, step: int) -> int:
        """World steps since the episode's distance last reached a new low, ``distance`` at world step ``step``
        included (0 when it is one)."""
        if distance < self._lowest - DISTANCE_TOLERANCE:
            self._lowest, self._lowest_at = distance, step
        return step - self._lowest_at

    def features(self, uncertainty: float, distance: float, previous_option: int | None) -> np.ndarray:
        """One meta-observation entry ``[u, d, one_hot(previous option)]`` minus the ablated part."""
        cfg = self.config
        parts: list[float] = []
        if cfg.ablation != "uncertainty":
            parts.append(uncertainty_feature(uncertainty, self.uncertainty_scale))
        if cfg.ablation != "distance":
            parts.append(min(distance / self.distance_scale, DISTANCE_CLIP))
        if cfg.ablation != "previous_action":
            one_hot = [0.0] * len(OPTIONS)
            if previous_option is not None:
                one_hot[previous_option] = 1.0
            parts.extend(one_hot)
        return np.asarray(parts, dtype=np.float32)

    def push(
        self,
        uncertainty: float,
        distance: float,
        previous_option: int | None,
        monitor: Sequence[float] = (),
        step: int = 0,
    ) -> np.ndarray:
        """Add the newest entry and return the stacked meta-observation (newest first), then ``monitor``
        (the plan monitor's features, interruptible plans only), then the stall feature of the state at
        world step ``step`` of the episode (``stall`` only)."""
        self._history.appendleft(self.features(uncertainty, distance, previous_option))
        maxlen = self._history.maxlen or 1
        parts = [*self._history, *([self._padding] * (maxlen - len(self._history)))]
        if self.config.interrupt:
            assert len(monitor) == self.config.monitor_features, f"the plan monitor gives 4 features, got {monitor!r}"
            parts.append(np.asarray(monitor, dtype=np.float32))
        if self.config.stall:
            parts.append(np.asarray([stall_feature(self.stalled_steps(distance, step))], dtype=np.float32))
        return np.concatenate(parts)

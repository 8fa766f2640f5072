"""Record episodes of the offline gym bridge (:class:`~wtp_meta.mdp.MetaEnv`) as bags (no ROS).

:class:`EpisodeRecorder` wraps a ``MetaEnv``; every episode between ``reset`` and its last
``step`` becomes one bag (:mod:`wtp_meta.recording.bag`) holding the topics and message types the
ROS graph publishes, built from the same records by the same conversion (:mod:`wtp_sim.interface.messages`):

==============================  ===================================================================
topic                           written
==============================  ===================================================================
``/wtp/sim/state``              after the reset and after every world step
``/wtp/sim/observation``        at every decision state (the vector part and the camera names)
``/wtp/sim/camera/<name>``      at every decision state, one image per camera (image envs)
``/wtp/reactive/action``        at every decision state
``/wtp/plan/request``           for every planning decision
``/wtp/plan/response``          for every planning decision
``/wtp/meta/decision``          when the chosen option has finished
``/wtp/episode``                at the end of the episode
==============================  ===================================================================

A decision state is the state where the meta-policy chooses: the start and the end of every option
except the last. Clock: synthetic and deterministic, so recording the same episode twice gives the
same stamps. World step ``i`` (0 = the reset) happens at ``i * control_period``
(``MetaConfig.control_period``, 0.05 s by default); the messages of one step follow at 1
microsecond intervals in the order state, decision (of the option that ended there), summary,
observation, cameras, reactive action, plan request, plan response. The world stands still while
the planner searches, as in the gym bridge, so plan responses are not delayed by their
``planning_time``; that field holds the measured search time. Header stamps equal the bag
timestamps. ``metadata.yaml``'s ``custom_data`` says ``wtp.clock: synthetic`` and names the env,
the episode's reset seed and the world's dynamics.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from wtp_meta.mdp import MetaEnv
from wtp_meta.recording.bag import EpisodeBag, episode_bag_path
from wtp_sim import TaskEnv
from wtp_sim.interface import messages, topics
from wtp_sim.interface.records import DecisionRecord, EpisodeRecord

EVENT_SPACING_NS = 1_000
"""Time between the messages of one world step (1 microsecond)."""
_STATE, _DECISION, _SUMMARY, _OBSERVATION, _CAMERA, _REACTIVE, _PLAN_REQUEST, _PLAN_RESPONSE = range(8)


class EpisodeRecorder(gym.Wrapper):
    """Wraps a :class:`MetaEnv` and records its episodes, one bag each (module docstring).

    Args:
        env: the meta-MDP to record (its ``on_world_step`` hook is taken over and chained).
        folder: where the bags go (``episode_bag_path(folder, env_name, episode)``).
        episodes: record only the first ``episodes`` episodes (None: all).
        first_episode: episode number of the first reset (bag name and message ``episode`` field).
        skip_existing: leave an existing bag alone and run that episode unrecorded (resuming);
            otherwise an existing bag raises :class:`~wtp_meta.recording.RecordingError`.

    An episode abandoned before it ends (a new ``reset`` or :meth:`close`) is discarded.
    """

    def __init__(
        self,
        env: MetaEnv,
        folder: Path,
        episodes: int | None = None,
        first_episode: int = 0,
        skip_existing: bool = False,
    ) -> None:
        super().__init__(env)
        self.meta: MetaEnv = env
        self.folder = Path(folder)
        self.episodes = episodes
        self.skip_existing = skip_existing
        self.next_episode = first_episode
        self.recorded: list[Path] = []
        """Bags finished by this recorder, in order."""
        self._first_episode = first_episode
        self._bag: EpisodeBag | None = None
        self._episode = 0
        self._decision_state: list[float] = []
        self._decision_step = 0
        self._pending: list[tuple[str, dict[str, Any], int]] = []
        self._control_period_ns = int(round(env.config.control_period * 1e9))
        self._chained_hook = env.on_world_step
        env.on_world_step = self._on_world_step

    # -- gymnasium API ---------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._discard()
        obs, info = self.meta.reset(seed=seed, options=options)
        self._episode, self.next_episode = self.next_episode, self.next_episode + 1
        if self.episodes is None or self._episode - self._first_episode < self.episodes:
            path = episode_bag_path(self.folder, self.meta.world.name, self._episode)
            if not (self.skip_existing and path.exists()):
                custom = {
                    "wtp.source": "offline gym bridge (wtp_meta.recording.offline)",
                    "wtp.clock": f"synthetic: world step * {self.meta.config.control_period} s",
                    "wtp.env": self.meta.world.name,
                    "wtp.reset_seed": str(seed),
                    "wtp.dynamics": self.meta.world.config.dynamics,
                }
                self._bag = EpisodeBag(path, custom_data=custom)
                self._write_state(0.0, False, False)
                self._write_decision_state()
        return obs, info

    def step(self, option):
        bag = self._bag
        if bag is None:
            return self.meta.step(option)
        self._pending = []
        obs, reward, terminated, truncated, info = self.meta.step(option)
        record: DecisionRecord = info["decision"]
        if record.plan is not None:
            self._write_plan(record)
        for topic, fields, stamp in self._pending:
            bag.write_fields(topic, fields, stamp)
        self._pending = []
        dim = self.meta.world.action_dim
        stamp = self._stamp(_DECISION)
        bag.write_fields(topics.DECISION.name, messages.meta_decision(self._renumbered(record), stamp, dim), stamp)
        if terminated or truncated:
            summary: EpisodeRecord = info["episode_summary"]
            stamp = self._stamp(_SUMMARY)
            summary_fields = messages.episode_summary(summary, stamp)
            summary_fields["episode"] = self._episode
            bag.write_fields(topics.EPISODE.name, summary_fields, stamp)
            self._bag = None
            bag.close()
            self.recorded.append(bag.path)
        else:
            self._write_decision_state()
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        """Discard an unfinished episode and give the wrapped env its own world-step hook back."""
        self._discard()
        self.meta.on_world_step = self._chained_hook

    # -- messages ------------------------------------------------------------------------------

    def _stamp(self, order: int) -> int:
        return self.meta.world.steps * self._control_period_ns + order * EVENT_SPACING_NS

    def _renumbered(self, record: DecisionRecord) -> DecisionRecord:
        return dataclasses.replace(record, episode=self._episode)

    def _on_world_step(self, world: TaskEnv, action: Any, executed: Any, world_info: dict[str, Any]) -> None:
        if self._bag is not None:
            terminated = bool(world_info["success"])
            # Same rule as TaskEnv.step, which the hook sees only through world_info.
            truncated = not terminated and world.steps >= world.max_steps
            snapshot = world.snapshot(self._episode, -1.0, terminated, truncated, bool(world_info.get("collision")))
            stamp = self._stamp(_STATE)
            self._pending.append((topics.STATE.name, messages.world_state(snapshot, stamp), stamp))
        if self._chained_hook is not None:
            self._chained_hook(world, action, executed, world_info)

    def _write_state(self, reward: float, terminated: bool, truncated: bool) -> None:
        assert self._bag is not None
        snapshot = self.meta.world.snapshot(self._episode, reward, terminated, truncated)
        stamp = self._stamp(_STATE)
        self._bag.write_fields(topics.STATE.name, messages.world_state(snapshot, stamp), stamp)

    def _write_decision_state(self) -> None:
        """Observation, camera images and reactive output of the state the meta-policy decides in."""
        assert self._bag is not None
        world = self.meta.world
        self._decision_state, self._decision_step = world.state_vector(), world.steps
        parts = world.observation_parts(world.observation())
        cameras = [name for name in world.camera_names if name in parts]
        stamp = self._stamp(_OBSERVATION)
        fields = messages.observation(self._episode, world.steps, cameras, parts.get("vector"), stamp)
        self._bag.write_fields(topics.OBSERVATION.name, fields, stamp)
        for name in cameras:
            stamp = self._stamp(_CAMERA)
            self._bag.write_fields(topics.camera(name).name, messages.image(parts[name], stamp, name), stamp)
        stamp = self._stamp(_REACTIVE)
        fields = messages.reactive_action(self.meta.reactive_output, self._episode, world.steps, stamp)
        self._bag.write_fields(topics.REACTIVE_ACTION.name, fields, stamp)

    def _write_plan(self, record: DecisionRecord) -> None:
        assert self._bag is not None and record.plan is not None
        stamp = self._decision_step * self._control_period_ns + _PLAN_REQUEST * EVENT_SPACING_NS
        meta = self.meta.config
        request = messages.plan_request(
            self.meta.world.name,
            self._decision_state,
            record.horizon,
            meta.planner_model,
            meta.planning_delay(record.horizon),
        )
        self._bag.write_fields(topics.PLAN_REQUEST.name, request, stamp)
        response = messages.plan_response(record.plan, self.meta.world.action_dim)
        self._bag.write_fields(topics.PLAN_RESPONSE.name, response, stamp + EVENT_SPACING_NS)

    def _discard(self) -> None:
        bag, self._bag = self._bag, None
        if bag is not None:
            bag.discard()


def record_episodes(
    env: MetaEnv,
    choose: Callable[[np.ndarray], int],
    folder: Path,
    seeds: list[int],
    first_episode: int = 0,
    skip_existing: bool = False,
) -> list[Path]:
    """Run and record one episode per reset seed with ``choose(obs) -> option``; the finished bags.

    Episode ``first_episode + i`` is reset with ``seeds[i]``. With ``skip_existing`` an episode
    whose bag exists is not run again.
    """
    recorder = EpisodeRecorder(env, folder, first_episode=first_episode, skip_existing=skip_existing)
    try:
        for i, seed in enumerate(seeds):
            if skip_existing and episode_bag_path(folder, env.world.name, first_episode + i).exists():
                recorder.next_episode += 1
                continue
            obs, _ = recorder.reset(seed=seed)
            while True:
                obs, _, terminated, truncated, _ = recorder.step(choose(obs))
                if terminated or truncated:
                    break
    finally:
        recorder.close()
    return recorder.recorded

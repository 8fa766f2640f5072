"""Record episodes of the offline gym bridge (:class:`~wtp_meta.meta_env.MetaEnv`) as bags (no ROS).

:class:`EpisodeRecorder` wraps a ``MetaEnv``; every episode between ``reset`` and its last
``step`` becomes one bag (:mod:`wtp_meta.recording`) holding the topics and message types the
ROS graph publishes:

=========================  ===============================  ==========================================
topic                      type                             written
=========================  ===============================  ==========================================
``/wtp/sim/state``         ``wtp_msgs/msg/WorldState``      after the reset and after every world step
``/wtp/sim/image``         ``sensor_msgs/msg/Image``        with each WorldState, image envs only (maze)
``/wtp/reactive/action``   ``wtp_msgs/msg/ReactiveAction``  at every decision state
``/wtp/plan/request``      ``wtp_msgs/srv/Plan_Request``    for every planning decision
``/wtp/plan/response``     ``wtp_msgs/srv/Plan_Response``   for every planning decision
``/wtp/meta/decision``     ``wtp_msgs/msg/MetaDecision``    when the chosen option has finished
``/wtp/episode``           ``wtp_msgs/msg/EpisodeSummary``  at the end of the episode
=========================  ===============================  ==========================================

Clock: synthetic and deterministic, so recording the same episode twice gives the same stamps.
World step ``i`` (0 = the reset) happens at ``i * control_period`` (``MetaConfig.control_period``,
0.05 s by default); the messages of one step follow at 1 microsecond intervals in the order
state, image, decision (of the option that ended there), summary, reactive action, plan
request, plan response. The world stands still while the planner searches, as in the gym
bridge, so plan responses are not delayed by their ``planning_time``; that field holds the
measured search time. Header stamps equal the bag timestamps. ``metadata.yaml``'s
``custom_data`` says ``wtp.clock: synthetic`` and names the env and the episode's reset seed.

``MetaDecision.cost`` is the meta-step's whole reward (planning cost plus -1 per executed world
step), so the costs of an episode sum to its ``EpisodeSummary.episode_return``.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from wtp_meta.meta_env import OPTIONS, MetaEnv
from wtp_meta.recording import EpisodeBag, episode_bag_path, typestore
from wtp_planner import PlanStatus
from wtp_sim import TaskEnv

EVENT_SPACING_NS = 1_000
"""Time between the messages of one world step (1 microsecond)."""
_STATE, _IMAGE, _DECISION, _SUMMARY, _REACTIVE, _PLAN_REQUEST, _PLAN_RESPONSE = range(7)
WORLD_STEP_REWARD = -1.0
"""The world env's reward per step (``wtp_sim.base``), recorded in ``WorldState.reward``."""


def is_image_env(world: TaskEnv) -> bool:
    """Whether the env's observation is an image (``(C, H, W)``), i.e. it also publishes images."""
    shape = getattr(world.observation_space, "shape", None) or ()
    return len(shape) == 3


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
        self._meta_step = 0
        self._decision_info: dict[str, Any] = {}
        self._types = typestore().types
        self._control_period_ns = int(round(env.config.control_period * 1e9))
        self._image = is_image_env(env.world)
        self._chained_hook = env.on_world_step
        env.on_world_step = self._on_world_step

    # -- gymnasium API ---------------------------------------------------------------------

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        self._discard()
        obs, info = self.meta.reset(seed=seed, options=options)
        self._episode, self.next_episode = self.next_episode, self.next_episode + 1
        self._meta_step = 0
        self._decision_info = info
        if self.episodes is None or self._episode - self._first_episode < self.episodes:
            path = episode_bag_path(self.folder, self.meta.world.name, self._episode)
            if not (self.skip_existing and path.exists()):
                custom = {
                    "wtp.source": "offline gym bridge (wtp_meta.offline_recording)",
                    "wtp.clock": f"synthetic: world step * {self.meta.config.control_period} s",
                    "wtp.env": self.meta.world.name,
                    "wtp.reset_seed": str(seed),
                }
                self._bag = EpisodeBag(path, custom_data=custom)
                self._write_world_state(reward=0.0, terminated=False, truncated=False)
                self._write_reactive_action()
        return obs, info

    def step(self, option):
        bag = self._bag
        if bag is None:
            return self.meta.step(option)
        option = int(option)
        if 0 < option < len(OPTIONS):
            self._write_plan(int(self.meta.config.horizons[option - 1]))
        decision_info = self._decision_info
        obs, reward, terminated, truncated, info = self.meta.step(option)
        self._write_decision(info["decision"], reward, decision_info)
        self._meta_step += 1
        self._decision_info = info
        if terminated or truncated:
            self._write_summary(info["episode_summary"])
            self._bag = None
            bag.close()
            self.recorded.append(bag.path)
        else:
            self._write_reactive_action()
        return obs, reward, terminated, truncated, info

    def close(self) -> None:
        """Discard an unfinished episode and give the wrapped env its own world-step hook back."""
        self._discard()
        self.meta.on_world_step = self._chained_hook

    # -- messages ------------------------------------------------------------------------------

    def _stamp(self, order: int) -> int:
        return self.meta.world.steps * self._control_period_ns + order * EVENT_SPACING_NS

    def _header(self, stamp_ns: int):
        sec, nanosec = divmod(stamp_ns, 1_000_000_000)
        return self._types["std_msgs/msg/Header"](
            stamp=self._types["builtin_interfaces/msg/Time"](sec=sec, nanosec=nanosec), frame_id=""
        )

    def _duration(self, seconds: float):
        sec, nanosec = divmod(int(round(seconds * 1e9)), 1_000_000_000)
        return self._types["builtin_interfaces/msg/Duration"](sec=sec, nanosec=nanosec)

    def _on_world_step(self, world: TaskEnv, action: Any, executed: Any, world_info: dict[str, Any]) -> None:
        if self._bag is not None:
            terminated = bool(world_info["success"])
            # Same rule as TaskEnv.step, which the hook sees only through world_info.
            truncated = not terminated and world.steps >= world.max_steps
            self._write_world_state(WORLD_STEP_REWARD, terminated, truncated)
        if self._chained_hook is not None:
            self._chained_hook(world, action, executed, world_info)

    def _write_world_state(self, reward: float, terminated: bool, truncated: bool) -> None:
        assert self._bag is not None
        world = self.meta.world
        stamp = self._stamp(_STATE)
        message = self._types["wtp_msgs/msg/WorldState"](
            header=self._header(stamp),
            env=world.name,
            episode=self._episode,
            task=world.task_index,
            step=world.steps,
            state=np.asarray(world.state_vector(), dtype=np.float64),
            distance_to_goal=float(world.distance_to_goal()),
            reward=float(reward),
            terminated=terminated,
            truncated=truncated,
            in_distribution=bool(world.in_distribution),
        )
        self._bag.write_message("/wtp/sim/state", message, stamp)
        if self._image:
            stamp = self._stamp(_IMAGE)
            rgb = np.ascontiguousarray(world.render(), dtype=np.uint8)
            height, width = rgb.shape[:2]
            image = self._types["sensor_msgs/msg/Image"](
                header=self._header(stamp),
                height=height,
                width=width,
                encoding="rgb8",
                is_bigendian=0,
                step=3 * width,
                data=rgb.reshape(-1),
            )
            self._bag.write_message("/wtp/sim/image", image, stamp)

    def _write_reactive_action(self) -> None:
        assert self._bag is not None
        action, uncertainty = self.meta.reactive.act_in(self.meta.world)  # memoised: the MetaEnv's own output
        stamp = self._stamp(_REACTIVE)
        message = self._types["wtp_msgs/msg/ReactiveAction"](
            header=self._header(stamp),
            episode=self._episode,
            step=self.meta.world.steps,
            action=np.asarray([action], dtype=np.float64),
            uncertainty=float(uncertainty),
        )
        self._bag.write_message("/wtp/reactive/action", message, stamp)

    def _write_plan(self, horizon: int) -> None:
        assert self._bag is not None
        world = self.meta.world
        # The bridge's planner memo: MetaEnv.step gets this very Plan back from it.
        plan = self.meta.plans.plan(world, horizon)
        stamp = self._stamp(_PLAN_REQUEST)
        request = self._types["wtp_msgs/srv/Plan_Request"](
            env=world.name, state=np.asarray(world.state_vector(), dtype=np.float64), horizon=horizon
        )
        self._bag.write_message("/wtp/plan/request", request, stamp)
        found = plan.status != PlanStatus.FAILED
        response = self._types["wtp_msgs/srv/Plan_Response"](
            success=found,
            message="" if found else "no action improves on the current state",
            status=plan.status.value,
            actions=np.asarray(plan.actions, dtype=np.float64),
            action_dim=1,
            nodes_expanded=int(plan.nodes_expanded),
            reaches_goal=plan.status == PlanStatus.GOAL,
            planning_time=self._duration(plan.planning_time_s),
        )
        self._bag.write_message("/wtp/plan/response", response, self._stamp(_PLAN_RESPONSE))

    def _write_decision(self, decision: dict[str, Any], reward: float, decision_info: dict[str, Any]) -> None:
        assert self._bag is not None
        stamp = self._stamp(_DECISION)
        fallback = bool(decision["fallback"])
        message = self._types["wtp_msgs/msg/MetaDecision"](
            header=self._header(stamp),
            episode=self._episode,
            meta_step=self._meta_step,
            option=int(decision["option"]),
            horizon=int(decision["horizon"]),
            uncertainty=float(decision_info["uncertainty"]),
            distance=float(decision_info["distance"]),
            cost=float(reward),
            planning_time=self._duration(decision["planning_time_s"]),
            steps_executed=int(decision["steps"]),
            nodes_expanded=int(decision["nodes_expanded"]),
            fallback=fallback,
            fallback_reason=f"empty plan (status {decision['plan_status']}): took the reactive action"
            if fallback
            else "",
        )
        self._bag.write_message("/wtp/meta/decision", message, stamp)

    def _write_summary(self, summary: dict[str, Any]) -> None:
        assert self._bag is not None
        stamp = self._stamp(_SUMMARY)
        message = self._types["wtp_msgs/msg/EpisodeSummary"](
            header=self._header(stamp),
            env=self.meta.world.name,
            episode=self._episode,
            task=self.meta.world.task_index,
            episode_return=float(summary["return"]),
            steps=int(summary["steps"]),
            meta_steps=int(summary["meta_steps"]),
            success=bool(summary["success"]),
            option_counts=np.asarray(summary["option_counts"], dtype=np.uint32),
            fallbacks=int(summary["fallbacks"]),
        )
        self._bag.write_message("/wtp/episode", message, stamp)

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

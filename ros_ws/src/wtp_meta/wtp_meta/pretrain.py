"""Planner demonstrations for behaviour cloning, and the ensemble pretraining built on them.

The expert is the planner without a depth limit (full A*: optimal actions). A rollout starts at
a task's start state and follows the expert; with probability ``deviation`` a uniformly random
action is executed instead, while the label stays the expert's action for the state the agent
was in. The deviations put states near the expert's path into the data (otherwise 10 tasks give
a few hundred distinct states) so the cloned policy can recover from small mistakes and from
action noise. A rollout ends at the goal, at the env's time limit, or in a dead end (no
expert plan).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wtp_planner import plan
from wtp_reactive import BCConfig, EnsembleNet, EnsembleSpec, ReactiveEnsemble, train_behaviour_cloning
from wtp_sim import TaskEnv

EXPERT_HORIZON = 10_000


@dataclass(frozen=True)
class Demonstrations:
    """Expert-labelled states: ``observations (N, *obs_shape)``, ``actions (N,)``, ``tasks (N,)``."""

    observations: np.ndarray
    actions: np.ndarray
    tasks: np.ndarray

    def __len__(self) -> int:
        return len(self.actions)


class Expert:
    """Optimal actions from the full A*, memoised along every plan it computes."""

    def __init__(self, max_expansions: int = 500_000) -> None:
        self.max_expansions = max_expansions
        self._next_action: dict[tuple, int | None] = {}

    def action(self, env: TaskEnv) -> int | None:
        """The optimal action in the env's current state, or None if the goal is unreachable."""
        key = (env.task_index, env.variant_index, env.state)
        if key not in self._next_action:
            model = env.world_model()
            result = plan(model, env.state, EXPERT_HORIZON, max_expansions=self.max_expansions)
            if not result.reaches_goal or not result.actions:
                self._next_action[key] = None
            else:
                # Every suffix of an optimal plan is optimal: memoise the whole path.
                state = env.state
                for action in result.actions:
                    self._next_action.setdefault((env.task_index, env.variant_index, state), action)
                    state = _model_step(model, state, action)
        return self._next_action[key]


def _model_step(model, state, action):
    for a, nxt in model.successors(state):
        if a == action:
            return nxt
    raise AssertionError("planner returned an action the model does not allow")


def collect_demonstrations(
    env: TaskEnv,
    tasks: Sequence[int],
    num_steps: int,
    seed: int,
    deviation: float = 0.25,
    expert: Expert | None = None,
) -> Demonstrations:
    """Collect ``num_steps`` expert-labelled states from rollouts on ``tasks``.

    Args:
        env: the world env (its action noise applies to the executed actions too).
        tasks: task indices to start rollouts from (uniformly); empty gives empty data.
        num_steps: number of labelled states to return.
        seed: seeds task choice, deviations and the env.
        deviation: probability of executing a random action instead of the expert's.
        expert: a memoised expert to share between calls.
    """
    shape = env.observation_space.shape
    if not tasks or num_steps <= 0:
        return Demonstrations(np.zeros((0, *shape), np.float32), np.zeros(0, np.int64), np.zeros(0, np.int64))
    expert = expert or Expert()
    rng = np.random.default_rng(seed)
    observations, actions, task_ids = [], [], []
    episode = 0
    while len(actions) < num_steps:
        task = int(tasks[int(rng.integers(len(tasks)))])
        obs, _ = env.reset(seed=seed * 1_000_003 + episode, options={"task": task})
        episode += 1
        done = False
        while not done and len(actions) < num_steps:
            label = expert.action(env)
            if label is None:
                break
            observations.append(obs)
            actions.append(label)
            task_ids.append(task)
            executed = env.random_action() if rng.random() < deviation else label
            obs, _, terminated, truncated, _ = env.step(executed)
            done = terminated or truncated
    return Demonstrations(
        np.stack(observations).astype(np.float32), np.asarray(actions, np.int64), np.asarray(task_ids, np.int64)
    )


def ensemble_spec_for(env: TaskEnv, members: int = 4) -> EnsembleSpec:
    """The paper's architecture for ``env``: ``image`` for 3-d observations, else ``vector``."""
    shape = tuple(int(s) for s in env.observation_space.shape)
    architecture = "image" if len(shape) == 3 else "vector"
    return EnsembleSpec(architecture, shape, int(env.action_space.n), members=members)


def pretrain_ensemble(
    env: TaskEnv, demos: Demonstrations, seed: int, bc: BCConfig | None = None, members: int = 4
) -> tuple[EnsembleNet, list[float]]:
    """A freshly initialised ensemble (seeded) behaviour-cloned on ``demos``."""
    import torch

    torch.manual_seed(seed)
    net = EnsembleNet(ensemble_spec_for(env, members))
    losses = train_behaviour_cloning(net, demos.observations, demos.actions, bc or BCConfig(), seed=seed)
    return net, losses


def uncertainty_report(
    ensemble: ReactiveEnsemble, in_distribution: Demonstrations, out_of_distribution: Demonstrations
) -> dict:
    """Mean uncertainty and expert agreement of the ensemble on held-out ID and OOD states."""

    def stats(demos: Demonstrations) -> dict[str, float | int | None]:
        if len(demos) == 0:
            return {"mean_uncertainty": None, "expert_agreement": None, "states": 0}
        actions, uncertainty = ensemble.predict(demos.observations)
        return {
            "mean_uncertainty": float(np.mean(uncertainty)),
            "expert_agreement": float(np.mean(actions == demos.actions)),
            "states": len(demos),
        }

    report = {"in_distribution": stats(in_distribution), "out_of_distribution": stats(out_of_distribution)}
    report["max_uncertainty"] = math.log(ensemble.spec.num_actions)
    return report

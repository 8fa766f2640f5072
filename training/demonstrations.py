"""Planner demonstrations for behaviour cloning, and the ensemble pretraining built on them.

The expert is the planner without a depth limit (full A*: optimal actions on the env's planning
problem, converted to env actions). A rollout starts at a task's start state and follows the
expert; with probability ``deviation`` a uniformly random action is executed instead, while the
label stays the expert's action for the state the agent was in. The deviations put states near
the expert's path into the data (otherwise 10 tasks give a few hundred distinct states) so the
cloned policy can recover from small mistakes and from action noise. A rollout ends at the goal,
at the env's time limit, or in a dead end (no expert plan).

Observations are stored as named parts (``TaskEnv.observation_parts``): one array per camera
and one for the vector part.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wtp_planner import PlannerConfig, PlanStatus, plan_from
from wtp_reactive import BCConfig, EnsembleNet, ReactiveEnsemble, spec_for, train_behaviour_cloning
from wtp_sim import TaskEnv
from wtp_sim.interface.records import Action

EXPERT_HORIZON = 10_000
EXPERT_PLANNER = PlannerConfig(max_expansions=500_000)


@dataclass(frozen=True)
class Demonstrations:
    """Expert-labelled states.

    Attributes:
        observations: observation part name -> ``(N, *shape)`` float32 array.
        actions: ``(N,)`` int64 (discrete) or ``(N, a)`` float32 (continuous) expert actions.
        tasks: ``(N,)`` task of each state.
    """

    observations: dict[str, np.ndarray]
    actions: np.ndarray
    tasks: np.ndarray

    def __len__(self) -> int:
        return len(self.actions)

    def row_keys(self) -> list[bytes]:
        """A digest of each row's observation (identifies repeated states)."""
        parts = [self.observations[name] for name in sorted(self.observations)]
        return [
            hashlib.blake2b(b"".join(p[i].tobytes() for p in parts), digest_size=16).digest() for i in range(len(self))
        ]

    def subset(self, mask: np.ndarray) -> Demonstrations:
        return Demonstrations({k: v[mask] for k, v in self.observations.items()}, self.actions[mask], self.tasks[mask])

    @classmethod
    def empty(cls, env: TaskEnv) -> Demonstrations:
        actions = np.zeros((0,), np.int64) if env.discrete else np.zeros((0, env.action_dim), np.float32)
        shapes = env.observation_shapes()
        return cls({k: np.zeros((0, *v), np.float32) for k, v in shapes.items()}, actions, np.zeros(0, np.int64))


class Expert:
    """Optimal actions from the full A*, memoised along the whole plan.

    Every suffix of an optimal plan is optimal, so each state the plan passes through (the search
    nodes mapped to env states, ``PlanningProblem.env_state``) gets its action remembered. For a
    continuous env those states are exact lattice positions, which a rollout meets again only when
    it follows the plan (float sums can differ in the last bit: then the memo just misses).
    """

    def __init__(self, config: PlannerConfig = EXPERT_PLANNER) -> None:
        self.config = config
        self._next_action: dict[tuple, Action | None] = {}

    def action(self, env: TaskEnv) -> Action | None:
        """The optimal action in the env's current state, or None if the goal is unreachable."""
        task, variant = env.task_index, env.variant_index
        key = (task, variant, env.state)
        if key not in self._next_action:
            result = plan_from(env, task, variant, env.state, EXPERT_HORIZON, self.config)
            # A blocked plan (the env cannot execute all of it) still starts with an optimal move.
            usable = result.reaches_goal or result.status is PlanStatus.BLOCKED
            if not usable or not result.actions:
                self._next_action[key] = None
                return None
            self._next_action[key] = result.actions[0]
            problem = env.planning_problem(task, variant, env.state)
            if problem.to_env_actions is None:  # search actions are env actions: walk the plan in the model
                node = problem.start
                for action in result.actions:
                    state = problem.env_state(node)
                    if state is not None:
                        self._next_action.setdefault((task, variant, state), action)
                    node = _model_step(problem.problem, node, action)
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
    if not tasks or num_steps <= 0:
        return Demonstrations.empty(env)
    expert = expert or Expert()
    rng = np.random.default_rng(seed)
    observations: dict[str, list[np.ndarray]] = {}
    actions: list[Action] = []
    task_ids: list[int] = []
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
            for name, part in env.observation_parts(obs).items():
                observations.setdefault(name, []).append(part)
            actions.append(label)
            task_ids.append(task)
            executed = env.random_action() if rng.random() < deviation else label
            obs, _, terminated, truncated, _ = env.step(executed)
            done = terminated or truncated
    return Demonstrations(
        {name: np.stack(parts).astype(np.float32) for name, parts in observations.items()},
        np.asarray(actions, np.int64 if env.discrete else np.float32),
        np.asarray(task_ids, np.int64),
    )


PRIOR_CALIBRATION_STATES = 2000
"""How many training states (the first ones) set a unit-scaled prior's gains."""


def pretrain_ensemble(
    env: TaskEnv,
    demos: Demonstrations,
    seed: int,
    bc: BCConfig | None = None,
    members: int = 4,
    prior_scale: float = 0.0,
    prior_unit: bool = False,
) -> tuple[EnsembleNet, list[float]]:
    """A freshly initialised ensemble (seeded) behaviour-cloned on ``demos`` (``prior_scale``: its random priors).

    ``prior_unit``: the priors are first scaled to unit spread over the first
    :data:`PRIOR_CALIBRATION_STATES` training states (``EnsembleNet.calibrate_prior``).
    """
    import torch

    torch.manual_seed(seed)
    net = EnsembleNet(spec_for(env.observation_shapes(), env.action_space, members, prior_scale, prior_unit))
    if prior_unit:
        first = {name: part[:PRIOR_CALIBRATION_STATES] for name, part in demos.observations.items()}
        net.calibrate_prior(ReactiveEnsemble(net).tensors(first))
    losses = train_behaviour_cloning(net, demos.observations, demos.actions, bc or BCConfig(), seed=seed)
    return net, losses


def uncertainty_report(
    ensemble: ReactiveEnsemble, train: Demonstrations, held_out_id: Demonstrations, ood: Demonstrations
) -> dict:
    """Mean uncertainty and expert agreement of the ensemble on three disjoint sets of states.

    * ``in_distribution_seen``: held-out ID states that also occur in the training set;
    * ``in_distribution_unseen``: held-out ID states that never occur in the training set;
    * ``out_of_distribution``: states of OOD tasks (never trained on).

    ``in_distribution`` is all held-out ID states together. The ID/OOD claim rests on the
    unseen ID states against the OOD states (docs/design.md).
    """
    seen = _seen(train, held_out_id)

    def stats(demos: Demonstrations) -> dict[str, float | int | None]:
        if len(demos) == 0:
            return {"mean_uncertainty": None, "expert_agreement": None, "states": 0}
        agrees, uncertainty = _judged(ensemble, demos)
        return {
            "mean_uncertainty": float(np.mean(uncertainty)),
            "expert_agreement": float(np.mean(agrees)),
            "states": len(demos),
        }

    return {
        "in_distribution": stats(held_out_id),
        "in_distribution_seen": stats(held_out_id.subset(seen)),
        "in_distribution_unseen": stats(held_out_id.subset(~seen)),
        "out_of_distribution": stats(ood),
        "uncertainty_scale": ensemble.uncertainty_scale,
        "quality": uncertainty_quality(ensemble, train, held_out_id, ood),
    }


def uncertainty_quality(
    ensemble: ReactiveEnsemble, train: Demonstrations, held_out_id: Demonstrations, ood: Demonstrations
) -> dict[str, float | None]:
    """How well the ensemble's uncertainty tells the states it does not know (issue 22).

    * ``auroc_unseen_id_vs_ood``: the probability that an OOD state has a higher uncertainty than
      a held-out ID state never seen in training (ties count half; Mann-Whitney), None without
      such states; ``auroc_id_vs_ood``: the same against every held-out ID state;
    * ``confidently_wrong_ood``: the share of OOD states where the ensemble's action is not the
      expert's (continuous: off by more than 10% of the bound on some axis) and its uncertainty is
      below the median uncertainty of the held-out ID states.
    """
    seen = _seen(train, held_out_id)
    _, id_u = _judged(ensemble, held_out_id)
    agrees, ood_u = _judged(ensemble, ood)
    unseen_u = id_u[~seen]
    return {
        "auroc_unseen_id_vs_ood": auroc(unseen_u, ood_u),
        "auroc_id_vs_ood": auroc(id_u, ood_u),
        "confidently_wrong_ood": float(np.mean(~agrees & (ood_u < np.median(id_u)))) if len(ood_u) else None,
    }


def _seen(train: Demonstrations, held_out_id: Demonstrations) -> np.ndarray:
    keys = set(train.row_keys())
    return np.array([k in keys for k in held_out_id.row_keys()], dtype=bool)


def _judged(ensemble: ReactiveEnsemble, demos: Demonstrations) -> tuple[np.ndarray, np.ndarray]:
    """Per state, whether the ensemble's action is the expert's, and its uncertainty."""
    if len(demos) == 0:
        return np.zeros(0, dtype=bool), np.zeros(0)
    actions, uncertainty = ensemble.predict(demos.observations)
    if ensemble.spec.head == "categorical":
        return np.asarray(actions == demos.actions), uncertainty
    bound = np.asarray(ensemble.spec.action_bound)  # continuous: within 10% of the bound of the expert's
    return np.all(np.abs(actions - demos.actions) <= 0.1 * bound, axis=1), uncertainty


def auroc(negatives: np.ndarray, positives: np.ndarray) -> float | None:
    """P(positive > negative) + P(equal) / 2 over all pairs (exact, by sorting)."""
    if len(negatives) == 0 or len(positives) == 0:
        return None
    neg = np.sort(np.asarray(negatives, dtype=np.float64))
    pos = np.asarray(positives, dtype=np.float64)
    below = np.searchsorted(neg, pos, side="left")
    not_above = np.searchsorted(neg, pos, side="right")
    return float(np.sum(below + 0.5 * (not_above - below)) / (len(neg) * len(pos)))

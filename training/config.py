"""The experiment configuration: one dataclass, one line of documentation per field.

A config fully determines a run (together with its seed); it is saved as ``config.json``
beside every model and result, and its :meth:`ExperimentConfig.run_tag` names the folder the
run lives in, so reruns with the same settings find and reuse finished work. Fields left at None
take the environment's own value (``TaskEnv.plan_horizons``, ``default_timesteps``,
``demo_steps``), so each fact lives on its env.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from wtp_meta.mdp import MetaConfig
from wtp_sim import EnvConfig, check_env_name, env_class


class ConfigError(ValueError):
    """An experiment setting outside its valid range."""


WRITTEN_WHEN_SET = (
    "dynamics",
    "planning",
    "planner_model",
    "interrupt",
    "deviation",
    "stall",
    "bootstrap",
    "prior",
    "prior_unit",
    "n_envs",
    "update",
)
"""Settings added after the committed records (issues 20, 22 and 24): ``config.json`` and the summaries
hold them only when they are not the default, so those records, and what is derived from them, stay as they
are (a missing field reads back as its default)."""


UPDATES = ("exact", "flat")
"""PPO's update steps (``ExperimentConfig.update``): :class:`training.ppo_update.MetaPPO`'s, bit for bit SB3's,
and :class:`training.flat_update.FlatUpdate`'s."""


def parse_training_mode(text: str) -> tuple[str, int]:
    """A training mode ``UPDATE/N_ENVS`` (``flat/8``: ``update`` and ``n_envs``, the benchmarks' notation) as a pair."""
    update, _, n_envs = text.strip().partition("/")
    if not n_envs.isdigit():
        raise ConfigError(f"a training mode is UPDATE/N_ENVS (for example flat/8), got {text!r}")
    return update, int(n_envs)


META_FIELDS = tuple(f.name for f in dataclasses.fields(MetaConfig))
"""The meta-MDP's settings, declared in ``MetaConfig`` (defaults, validation) and repeated here as flat fields
of the same names and defaults (the record schema of ``config.json`` and the command line; a test holds them
equal); :meth:`ExperimentConfig.meta_config` hands them over by name."""


@dataclass(frozen=True)
class ExperimentConfig:
    """Everything that defines one training/evaluation run of one env (the seed aside)."""

    env: str = "maze"
    """Environment name (python -m training reproduce --help lists them)."""
    alpha: float = MetaConfig.alpha
    """Planning cost per unit of plan horizon."""
    noise: float = EnvConfig.noise
    """Action noise epsilon of the world env, in [0, 1]."""
    id_fraction: float = EnvConfig.id_fraction
    """Fraction of the 20 tasks that are in-distribution for the reactive policy, in [0, 1]."""
    history: int = MetaConfig.history
    """Meta-observations stacked in the meta-state (n)."""
    ablation: str = MetaConfig.ablation
    """Meta-observation component removed: none, distance, history, previous_action, uncertainty."""
    timesteps: int | None = None
    """PPO meta-steps; none: the env's default_timesteps."""
    horizons: tuple[int, ...] | None = None
    """Short,medium,long plan horizons; none: the env's plan_horizons (the paper's table)."""
    planning_cost: str = MetaConfig.planning_cost
    """Planning cost mode: alpha (alpha * k) or latency (measured time / control_period)."""
    control_period: float = MetaConfig.control_period
    """Seconds per world step in latency mode."""
    dynamics: str = EnvConfig.dynamics
    """World dynamics: static (the paper) or moving (obstacles patrol; doorkey, maze, navigation; docs/moving.md)."""
    planning: str = MetaConfig.planning
    """While a plan is made: blocking (the agent stands still), async (it acts reactively, then runs the plan's timetable) or anchored (then goes on from its place on the plan); docs/moving.md."""
    planner_model: str = MetaConfig.planner_model
    """The planner's model of moving obstacles: snapshot or predictive (docs/moving.md)."""
    interrupt: bool = MetaConfig.interrupt
    """Interruptible plans: the meta-policy may continue or interrupt a plan at every world step (docs/moving.md)."""
    deviation: str = MetaConfig.deviation
    """With interrupt: the plan monitor's deviation, step (the last step did other than asked) or plan (the agent is off the plan's predicted states); docs/moving.md."""
    stall: bool = MetaConfig.stall
    """The meta-observation gains the world steps since the distance last fell to a new low (not the paper's method; docs/oracle_gap.md)."""
    demo_steps: int | None = None
    """Planner-labelled states collected from ID tasks for behaviour cloning; none: the env's demo_steps."""
    demo_deviation: float = 0.25
    """Probability of a random executed action during demonstration rollouts."""
    bc_epochs: int = 30
    """Behaviour-cloning epochs."""
    bc_batch_size: int = 64
    """Behaviour-cloning minibatch size."""
    members: int = 4
    """Ensemble size M."""
    bootstrap: bool = False
    """Bootstrapped ensemble: each member behaviour-cloned on its own resample of the demonstrations (not the paper's method; docs/oracle_gap.md)."""
    prior: float = 0.0
    """Randomized prior functions: each ensemble member adds this many times the output of its own fixed random network (0: off, the paper; not the paper's method; docs/oracle_gap.md)."""
    prior_unit: bool = False
    """With ``prior``: each member's prior scaled, before training, to unit spread over the training states, so ``prior`` is in those units (not the paper's method; docs/oracle_gap.md)."""
    episodes: int = 300
    """Evaluation episodes per seed and method."""
    ent_coef: float = 0.0
    """PPO entropy bonus; 0.0 is SB3's default (the paper uses SB3 defaults)."""
    gamma: float = 0.99
    """PPO discount per meta-step; 0.99 is SB3's default."""
    n_steps: int = 2048
    """PPO rollout length (meta-steps per update); 2048 is SB3's default."""
    n_envs: int = 1
    """Meta-envs PPO collects each rollout from, n_steps / n_envs steps each (1: the paper's records; more is faster and trains other weights; docs/benchmarks.md)."""
    update: str = "exact"
    """PPO's update step: exact (SB3's arithmetic bit for bit, the committed records) or flat (the same losses and Adam in numpy on one parameter vector: faster, rounded differently; docs/benchmarks.md)."""
    normalize_reward: bool = False
    """Scale PPO's rewards by a running estimate of the return's standard deviation (SB3 VecNormalize, rewards only)."""
    net_width: int = 64
    """Width of the two hidden layers of the policy and value networks; 64 is SB3's default."""
    joint_training: bool = False
    """Keep behaviour-cloning the ensemble on the planner's state-action pairs during PPO (buffer 10,000; every 2,048 steps 3 epochs, batch 64, lr 1e-4)."""
    worsen: float = 0.0
    """Degrade the ensemble by Gaussian weight noise of this many weight standard deviations and fine-tune the converged default meta-policy on it for timesteps steps (0: off)."""
    extra: dict[str, Any] = field(default_factory=dict)
    """Free-form settings of later experiments (kept in config.json, not in the run tag)."""

    def __post_init__(self) -> None:
        try:
            check_env_name(self.env)
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        cls = env_class(self.env)
        object.__setattr__(self, "horizons", tuple(self.horizons or cls.plan_horizons))
        if not self.interrupt:  # the plan monitor's setting: without interruptible plans the run is the same
            object.__setattr__(self, "deviation", "step")
        if self.timesteps is None:
            object.__setattr__(self, "timesteps", cls.default_timesteps)
        if self.demo_steps is None:
            object.__setattr__(self, "demo_steps", cls.demo_steps)
        if not (isinstance(self.timesteps, int) and self.timesteps > 0):
            raise ConfigError(f"timesteps must be a positive integer, got {self.timesteps!r}")
        if not (isinstance(self.ent_coef, (int, float)) and self.ent_coef >= 0.0):
            raise ConfigError(f"ent_coef must be a number >= 0, got {self.ent_coef!r}")
        if not (isinstance(self.gamma, (int, float)) and 0.0 < self.gamma <= 1.0):
            raise ConfigError(f"gamma must be in (0, 1], got {self.gamma!r}")
        if not (isinstance(self.worsen, (int, float)) and 0.0 <= self.worsen <= 10.0):
            raise ConfigError(f"worsen must be a number in [0, 10] (weight standard deviations), got {self.worsen!r}")
        if not isinstance(self.bootstrap, bool):
            raise ConfigError(f"bootstrap must be true or false, got {self.bootstrap!r}")
        if isinstance(self.prior, bool) or not (isinstance(self.prior, (int, float)) and 0.0 <= self.prior <= 100.0):
            raise ConfigError(f"prior must be a number in [0, 100] (0: no prior functions), got {self.prior!r}")
        if not isinstance(self.prior_unit, bool) or (self.prior_unit and not self.prior):
            raise ConfigError(f"prior_unit must be true or false, and true needs prior > 0, got {self.prior_unit!r}")
        if self.worsen > 0.0 and self.joint_training:
            raise ConfigError("worsen and joint_training are separate experiments: set one of them")
        for name in ("n_steps", "net_width"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 2):
                raise ConfigError(f"{name} must be an integer >= 2, got {getattr(self, name)!r}")
        if not (isinstance(self.n_envs, int) and not isinstance(self.n_envs, bool) and self.n_envs >= 1):
            raise ConfigError(f"n_envs must be a positive integer, got {self.n_envs!r}")
        if self.n_steps % self.n_envs or self.n_steps // self.n_envs < 2:
            raise ConfigError(
                f"n_envs must divide n_steps ({self.n_steps}) into rollouts of at least 2 steps per env, got {self.n_envs}"
            )
        if self.n_envs > 1 and self.joint_training:
            raise ConfigError("joint_training trains on one meta-env: n_envs must be 1 with it")
        if self.update not in UPDATES:
            raise ConfigError(f"update must be one of {', '.join(UPDATES)}, got {self.update!r}")
        if self.update == "flat" and self.ent_coef != 0.0:
            raise ConfigError(
                f"update flat computes PPO without an entropy bonus: ent_coef must be 0, got {self.ent_coef}"
            )
        if not (isinstance(self.episodes, int) and self.episodes > 0):
            raise ConfigError(f"episodes must be a positive integer, got {self.episodes!r}")
        if not (isinstance(self.demo_steps, int) and self.demo_steps >= 0):
            raise ConfigError(f"demo_steps must be a non-negative integer, got {self.demo_steps!r}")
        if not 0.0 <= self.demo_deviation <= 1.0:
            raise ConfigError(f"demo_deviation must be in [0, 1], got {self.demo_deviation!r}")
        for name in ("bc_epochs", "bc_batch_size", "members"):
            value = getattr(self, name)
            if not (isinstance(value, int) and value >= 1):
                raise ConfigError(f"{name} must be a positive integer, got {value!r}")
        if self.dynamics == "moving" and not cls.moving_supported:
            raise ConfigError(f"{self.env} has no moving obstacles: dynamics must be static for it")
        try:  # the component configs validate their own fields with clear messages
            self.env_config()
            self.meta_config()
        except ValueError as exc:
            raise ConfigError(str(exc)) from None

    def env_config(self, noise: float | None = None) -> EnvConfig:
        """The world-env settings (``noise`` overrides the action noise, e.g. 0 for demonstrations)."""
        return EnvConfig(
            id_fraction=self.id_fraction, noise=self.noise if noise is None else noise, dynamics=self.dynamics
        )

    def meta_config(self) -> MetaConfig:
        """The meta-MDP settings."""
        return MetaConfig(**{name: getattr(self, name) for name in META_FIELDS})

    def demo_tag(self) -> str:
        """Names the demonstration set (what it depends on)."""
        tag = f"id{self.id_fraction:.2f}_n{self.demo_steps}_dev{self.demo_deviation:.2f}"
        return tag if self.dynamics == "static" else f"{tag}_{self.dynamics}"  # collected in that world

    def ensemble_tag(self, seed: int) -> str:
        """Names a pretrained ensemble (demonstrations, BC settings, seed)."""
        boot = "_boot" if self.bootstrap else ""
        prior = f"_prior{self.prior:g}{'u' if self.prior_unit else ''}" if self.prior else ""
        return f"{self.demo_tag()}_e{self.bc_epochs}_b{self.bc_batch_size}_m{self.members}{boot}{prior}_seed{seed}"

    def run_tag(self) -> str:
        """Names the meta-policy run folder: every setting that changes training."""
        parts = [
            f"alpha{self.alpha:g}",
            f"noise{self.noise:g}",
            f"id{self.id_fraction:g}",
            f"h{self.history}",
            self.ablation,
            f"t{self.timesteps}",
        ]
        if self.planning_cost != "alpha":
            parts.append(f"latency{self.control_period:g}")
        if self.dynamics != "static":
            parts.append(self.dynamics)
        if self.planning != "blocking":
            parts.append(self.planning)
        if self.planner_model != "snapshot":
            parts.append(self.planner_model)
        if self.interrupt:
            parts.append("interrupt")
        if self.deviation != "step":
            parts.append(f"dev{self.deviation}")
        if self.stall:
            parts.append("stall")
        if self.ent_coef != 0.0:
            parts.append(f"ent{self.ent_coef:g}")
        if self.gamma != 0.99:
            parts.append(f"gamma{self.gamma:g}")
        if self.n_steps != 2048:
            parts.append(f"n{self.n_steps}")
        if self.n_envs != 1:
            parts.append(f"envs{self.n_envs}")
        if self.update != "exact":
            parts.append(f"upd{self.update}")
        if self.normalize_reward:
            parts.append("normrew")
        if self.net_width != 64:
            parts.append(f"w{self.net_width}")
        if self.joint_training:
            parts.append("joint")
        if self.worsen > 0.0:
            parts.append(f"worsen{self.worsen:g}")
        if self.horizons != env_class(self.env).plan_horizons:
            parts.append("k" + "-".join(map(str, self.horizons or ())))
        default = ExperimentConfig(env=self.env)
        if self.ensemble_tag(0) != default.ensemble_tag(0):
            parts.append(self.ensemble_tag(0).rsplit("_seed", 1)[0])
        return "_".join(parts)

    def is_default(self) -> bool:
        """Whether this is the env's default configuration (the one Table 1 and Table 2 report)."""
        return self.run_tag() == ExperimentConfig(env=self.env, episodes=self.episodes).run_tag()

    def to_dict(self) -> dict[str, Any]:
        """The config as JSON data; the fields of :data:`WRITTEN_WHEN_SET` only when not at their default."""
        data = dataclasses.asdict(self)
        data["horizons"] = list(self.horizons or ())
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        for name in WRITTEN_WHEN_SET:
            if data[name] == defaults[name]:
                del data[name]
        return data

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ExperimentConfig:
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"unknown config keys {unknown}; valid keys: {', '.join(sorted(known))}")
        return cls(**data)

    def replace(self, **changes: Any) -> ExperimentConfig:
        return dataclasses.replace(self, **changes)

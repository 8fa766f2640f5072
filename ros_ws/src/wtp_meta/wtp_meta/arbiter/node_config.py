"""Parameters of ``arbiter_node`` (ROS-free, so bringup and tests build them without ROS)."""

from __future__ import annotations

from dataclasses import dataclass

from wtp_meta.mdp import MetaConfig
from wtp_sim.env_config import EnvConfig

GRAPH_META_FIELDS = (
    "alpha",
    "horizons",
    "history",
    "ablation",
    "planning_cost",
    "control_period",
    "planning",
    "planner_model",
    "interrupt",
    "deviation",
    "stall",
)
"""The ``MetaConfig`` settings the graph runs, declared below under the same names and defaults (ROS
parameters are flat) and validated by ``MetaConfig`` alone (:meth:`ArbiterNodeConfig.meta_config`).
That is every ``MetaConfig`` setting."""


@dataclass(frozen=True)
class ArbiterNodeConfig:
    """Parameters of the arbiter node. The meta-MDP fields must be those the policy was trained with."""

    env: str = "maze"
    """Environment of the graph (wtp_sim.env_names())."""
    meta_policy: str = ""
    """Path of the meta-policy file (meta_policy.pt); required."""
    ensemble: str = ""
    """Path of the reactive ensemble file (its uncertainty scale normalises the meta-observation); required."""
    dynamics: str = EnvConfig.dynamics
    """static or moving: the simulator's world (recorded with the bags; the arbiter itself does the same either way)."""
    alpha: float = MetaConfig.alpha
    """Planning cost per unit of plan horizon (planning_cost alpha)."""
    horizons: tuple[int, ...] = ()
    """Short, medium, long plan horizons; empty: the env's plan_horizons."""
    history: int = MetaConfig.history
    """Meta-observations stacked in the meta-state."""
    ablation: str = MetaConfig.ablation
    """Meta-observation component removed (none, distance, history, previous_action, uncertainty)."""
    planning_cost: str = MetaConfig.planning_cost
    """alpha (alpha * k) or latency (the planner's measured time / control_period)."""
    control_period: float = MetaConfig.control_period
    """Seconds per world step (planning_cost latency)."""
    planning: str = MetaConfig.planning
    """blocking (the agent waits for the plan: the Plan service) or async (it acts reactively while the
    planner searches: the Plan action; with planning_cost latency it takes one reactive step per
    control_period, in real time, until the plan is in)."""
    planner_model: str = MetaConfig.planner_model
    """snapshot (plans among the movers frozen where they are) or predictive (their schedule known): sent with
    every plan request; the planner answers with that model."""
    interrupt: bool = MetaConfig.interrupt
    """Interruptible plans: a plan runs one world step per meta-step, and the meta-policy continues or
    interrupts it (a policy trained with interrupt true; its file has the fifth option, CONTINUE)."""
    deviation: str = MetaConfig.deviation
    """Interruptible plans: the monitor's deviation, step (the last step did other than asked) or plan (the agent
    is off the plan's predicted states; a policy trained with deviation plan)."""
    stall: bool = MetaConfig.stall
    """The stall feature ends the meta-observation (a policy trained with stall true)."""
    episodes: int = 1
    """Episodes to run before the node exits."""
    task: int = -1
    """Task of every episode; -1 draws it from the episode seed."""
    seed: int = 0
    """Run seed: episode i uses wtp_meta.arbiter.episode_seed(seed, i), as the offline evaluation."""
    plan_timeout: float = 2.0
    """Seconds to wait for a plan before falling back to the reactive action."""
    lost_planner_timeout: float = 0.05
    """Seconds to wait for a plan while the planner is known to be lost (after a timeout, until it answers again)."""
    lost_planner_probe: float = 1.0
    """Asynchronous planning: seconds between the goals sent while the planner is lost and its action reads not
    ready (the decisions in between fall back at once); the readiness check can read false while it serves."""
    timeout: float = 10.0
    """Seconds to wait for a simulator answer or a reactive output before the episode ends incomplete."""
    startup_timeout: float = 30.0
    """Seconds to wait for the simulator and the reactive node at start and after a loss."""
    planner_wait: float = 5.0
    """Seconds to wait for the planner at start; after that a missing planner means fallback decisions."""
    record_dir: str = ""
    """Folder for one MCAP bag per episode (wtp_meta.recording); empty: no recording."""
    summary_path: str = ""
    """Write the episode records (and, with keep_decisions, every decision) there as JSON at the end; empty: off."""
    keep_decisions: bool = False
    """Keep every decision record of the run (tests, benchmarks); off for long runs, whose memory must stay flat."""
    torch_threads: int = 1
    """Torch threads of this process: the meta-policy's one small forward pass per decision is fastest
    single-threaded, and idle intra-op threads spin on the cores the other nodes need."""

    def __post_init__(self) -> None:
        EnvConfig(dynamics=self.dynamics)  # names the valid dynamics
        if self.episodes < 1:
            raise ValueError(f"episodes must be at least 1, got {self.episodes}")
        for name in ("plan_timeout", "lost_planner_timeout", "lost_planner_probe", "timeout", "startup_timeout"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be a positive number of seconds, got {getattr(self, name)}")
        if not (isinstance(self.torch_threads, int) and self.torch_threads >= 1):
            raise ValueError(f"torch_threads must be an integer >= 1, got {self.torch_threads!r}")
        if self.planner_wait < 0:
            raise ValueError(f"planner_wait must be >= 0 seconds, got {self.planner_wait}")

    def check_models(self) -> None:
        """ValueError unless both model files are given: the node cannot run without them."""
        if not self.meta_policy or not self.ensemble:
            raise ValueError("parameters meta_policy (a meta_policy.pt) and ensemble (a .pt) are required")

    def meta_config(self) -> MetaConfig:
        """The meta-MDP of the policy (resolved horizons; MetaConfigError names a bad setting)."""
        values = {name: getattr(self, name) for name in GRAPH_META_FIELDS}
        values["horizons"] = tuple(self.horizons) or None
        return MetaConfig.for_env(self.env, **values)

    @staticmethod
    def meta_parameters(meta: MetaConfig) -> dict:
        """The :data:`GRAPH_META_FIELDS` of ``meta`` as this config's fields (what bringup passes)."""
        values = {name: getattr(meta, name) for name in GRAPH_META_FIELDS}
        values["horizons"] = tuple(meta.horizons or ())
        return values

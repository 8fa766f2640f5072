"""Interruptible plans (issue 24): CONTINUE, interruption, the plan monitor, and the paper's returns when always continuing."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from training.config import ConfigError, ExperimentConfig
from wtp_meta.arbiter import Arbiter, MetaPolicyFileError
from wtp_meta.mdp import CONTINUE, MetaConfig, MetaConfigError, MetaEnv, MetaObservationBuilder, OptionError
from wtp_sim import EnvConfig, make_env
from wtp_sim.interface.records import REACTIVE, ReactiveOutput


class Wandering:
    """A deterministic reactive option whose action depends on what it sees."""

    uncertainty_scale = 1.0

    def act(self, observation):
        return ReactiveOutput(int(abs(float(np.asarray(observation).sum()) * 1000)) % 4, 0.1)


def run(env: MetaEnv, seed: int, choose) -> tuple[float, list, dict]:
    """One episode; ``choose(obs, step)`` gives the meta-action. Returns (return, world actions, summary)."""
    obs, _ = env.reset(seed=seed)
    total, actions, done, step = 0.0, [], False, 0
    while not done:
        obs, reward, terminated, truncated, info = env.step(choose(obs, step))
        total += reward
        actions.extend(info["decision"].actions)
        done, step = terminated or truncated, step + 1
    return total, actions, info["episode_summary"]


def interruptible(name: str, noise: float = 0.0, dynamics: str = "static", **meta) -> MetaEnv:
    world = make_env(name, EnvConfig(noise=noise, dynamics=dynamics))
    return MetaEnv(world, Wandering(), MetaConfig(interrupt=True, **meta))


@pytest.mark.parametrize(
    "name, planning, dynamics",
    [
        ("maze", "blocking", "static"),
        ("doorkey", "blocking", "static"),
        ("boxpush", "blocking", "static"),
        ("maze", "async", "static"),
        ("boxpush", "async", "static"),
        ("maze", "async", "moving"),
        ("doorkey", "async", "moving"),
    ],
)
@pytest.mark.parametrize("option", [1, 2, 3])
def test_always_continuing_a_fixed_option_gives_the_papers_episode(name, planning, dynamics, option):
    """A plan option, then CONTINUE while it runs: the same world actions, return and option count as the paper's
    fixed option (one plan per meta-step), with one meta-step per executed plan step. With asynchronous
    planning the plan runs after the reactive steps of its planning ticks, which are not plan steps: the
    plan continues from its first action after them."""
    paper = MetaEnv(make_env(name, EnvConfig(dynamics=dynamics)), Wandering(), MetaConfig(planning=planning))
    env = interruptible(name, dynamics=dynamics, planning=planning)
    for seed in range(3):
        expected = run(paper, seed, lambda obs, step: option)
        got = run(env, seed, lambda obs, step: CONTINUE if obs[-4] == 1.0 else option)
        assert got[1] == expected[1]
        assert got[0] == pytest.approx(expected[0], abs=1e-9)
        assert got[2].option_counts == expected[2].option_counts and got[2].interruptions == 0
        assert got[2].meta_steps == expected[2].meta_steps + got[2].continues
        assert got[2].steps == expected[2].steps


def test_the_monitor_follows_the_plan_and_an_option_interrupts_it():
    env = interruptible("maze")
    obs, _ = env.reset(seed=0, options={"task": 1})
    assert obs.shape == env.observation_space.shape == (MetaConfig().observation_size + 4,)
    assert list(obs[-4:]) == [0.0, 0.0, 0.0, 0.0]  # no plan running
    horizon = env.config.horizon(3)
    obs, reward, *_, info = env.step(3)  # a long plan: charged alpha*k + 1, one step run
    record = info["decision"]
    assert record.steps_executed == 1 and not record.continued and reward == pytest.approx(-0.5 * horizon - 1)
    length = len(record.plan.actions)
    assert length > 2, "the test needs a plan of 3 or more steps"
    assert obs[-4:] == pytest.approx([1.0, 1 / length, (length - 1) / horizon, 0.0])
    obs, reward, *_, info = env.step(CONTINUE)
    assert info["decision"].continued and info["decision"].option == 3 and reward == -1.0
    assert info["decision"].actions == (record.plan.actions[1],)
    assert obs[-4:] == pytest.approx([1.0, 2 / length, (length - 2) / horizon, 0.0])
    obs, reward, *_, info = env.step(REACTIVE)  # interrupts: the rest of the plan is dropped
    assert info["decision"].interrupted and not info["decision"].continued and reward == -1.0
    assert list(obs[-4:]) == [0.0, 0.0, 0.0, 0.0]
    obs, reward, *_, info = env.step(CONTINUE)  # nothing runs: the reactive option
    assert info["decision"].option == REACTIVE and not info["decision"].continued and reward == -1.0


def test_the_monitor_counts_steps_that_noise_changed():
    env = interruptible("maze", noise=1.0)  # every action is redrawn: about 3 in 4 differ
    deviated = []
    for seed in range(5):
        obs, _ = env.reset(seed=seed)
        obs, *_ = env.step(3)
        while obs[-4] == 1.0:
            deviated.append(obs[-1])
            obs, *_, terminated, truncated, _ = env.step(CONTINUE)
            if terminated or truncated:
                break
    assert deviated and 0.5 < float(np.mean(deviated)) < 0.95 and set(deviated) == {0.0, 1.0}


def monitored_steps(env: MetaEnv, seeds, option: int = 3) -> list[tuple[bool, float]]:
    """Per world step of a running long plan: (a mover blocked the step, the monitor's deviation entry after it)."""
    steps: list[tuple[bool, float]] = []
    blocked: list[bool] = []
    env.on_world_step = lambda world, action, executed, info: blocked.append(bool(info.get("collision")))
    for seed in seeds:
        obs, _ = env.reset(seed=seed)
        action, done = option, False
        while not done:
            obs, _, terminated, truncated, _ = env.step(action)
            done = terminated or truncated
            if not done and obs[-4] == 1.0:  # a plan still runs: what its monitor says after the step
                steps.append((blocked[-1], float(obs[-1])))
            action = CONTINUE if obs[-4] == 1.0 else option
    return steps


def test_the_monitors_deviation_from_the_plan_stays_set_once_a_mover_put_the_agent_off_it():
    """deviation plan: the agent is not where the plan predicted. A step a mover blocked sets it, as it sets the
    step deviation; unlike that one it stays set on the steps after, since the agent is behind the plan."""
    plan_mode = monitored_steps(interruptible("maze", dynamics="moving", deviation="plan"), range(12))
    step_mode = monitored_steps(interruptible("maze", dynamics="moving"), range(12))
    assert any(b for b, _ in plan_mode), "no plan step met a mover"
    assert all(flag == 1.0 for b, flag in plan_mode if b)
    assert all(flag == 1.0 for b, flag in step_mode if b)
    assert all(flag == 0.0 for b, flag in step_mode if not b)  # the step deviation lasts one step
    assert any(flag == 1.0 for b, flag in plan_mode if not b)  # the plan deviation stays
    # with no movers and no noise every plan is exact, so the agent never leaves it
    assert all(flag == 0.0 for _, flag in monitored_steps(interruptible("maze", deviation="plan"), range(4)))


def test_the_deviation_setting_needs_interrupt_and_names_its_values():
    assert MetaConfig(deviation="plan").deviation == "step"  # without a running plan's monitor: the same settings
    assert ExperimentConfig(env="maze", deviation="plan").run_tag() == ExperimentConfig(env="maze").run_tag()
    moving = ExperimentConfig(env="maze", dynamics="moving", interrupt=True, deviation="plan")
    assert "_moving_interrupt_devplan_" in moving.run_tag()
    with pytest.raises(MetaConfigError, match="deviation must be one of step, plan; got 'far'"):
        MetaConfig(interrupt=True, deviation="far")


def test_the_summary_counts_continues_and_interruptions_and_only_then_writes_them():
    env = interruptible("maze")
    _, _, summary = run(env, 0, lambda obs, step: 3 if step % 3 == 0 else CONTINUE)
    assert summary.continues > 0 and summary.interruptions > 0
    assert {"continues", "interruptions"} <= set(summary.to_dict())
    _, _, paper = run(MetaEnv(make_env("maze"), Wandering(), MetaConfig()), 0, lambda obs, step: 1)
    assert "continues" not in paper.to_dict() and "interruptions" not in paper.to_dict()


def test_continue_is_a_meta_action_only_with_interruptible_plans():
    paper = MetaEnv(make_env("maze"), Wandering(), MetaConfig())
    paper.reset(seed=0)
    assert paper.action_space.n == 4 and interruptible("maze").action_space.n == 5
    with pytest.raises(OptionError, match=r"option must be in \[0, 3\] \(reactive, short, medium, long\), got 4"):
        paper.step(CONTINUE)
    env = interruptible("maze")
    env.reset(seed=0)
    with pytest.raises(OptionError, match=r"\[0, 4\] \(reactive, short, medium, long, continue\), got 5"):
        env.step(5)


def test_bad_interrupt_values_and_a_policy_without_the_monitor_are_refused_with_a_reason():
    with pytest.raises(MetaConfigError, match="interrupt must be true or false, got 'yes'"):
        MetaConfig(interrupt="yes")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="interrupt must be true or false"):
        ExperimentConfig(env="maze", interrupt=1)  # type: ignore[arg-type]
    # the graph runs interruptible plans, but only with a policy trained with them (the monitor's features)
    paper_policy = SimpleNamespace(
        observation_space=SimpleNamespace(shape=(MetaObservationBuilder(MetaConfig.for_env("maze"), 1.0, 1.0).size,))
    )
    with pytest.raises(MetaPolicyFileError, match=r"interrupt=True gives \(\d+,\)"):
        Arbiter("maze", paper_policy, MetaConfig(interrupt=True), uncertainty_scale=1.0, distance_scale=1.0)  # type: ignore[arg-type]


def test_the_default_config_and_its_records_do_not_change():
    cfg = ExperimentConfig(env="maze")
    assert "interrupt" not in cfg.to_dict() and "interrupt" not in cfg.meta_config().to_dict()
    assert ExperimentConfig(env="maze", interrupt=True).run_tag() == cfg.run_tag() + "_interrupt"


class Drifting:
    """Navigation's reactive option stand-in: a small step east."""

    uncertainty_scale = 1.0

    def act(self, observation):
        return ReactiveOutput((0.01, 0.0), 0.1)


def test_a_continuous_env_continues_its_plans_exactly_and_without_deviations():
    paper = MetaEnv(make_env("navigation"), Drifting(), MetaConfig())
    env = MetaEnv(make_env("navigation"), Drifting(), MetaConfig(interrupt=True))
    deviated = []

    def choose(obs, step):
        deviated.append(obs[-1])
        return CONTINUE if obs[-4] == 1.0 else 2

    for seed in range(2):
        expected = run(paper, seed, lambda obs, step: 2)
        got = run(env, seed, choose)
        assert got[1] == expected[1] and got[0] == expected[0] and got[2].continues > 0
    assert max(deviated) == 0.0  # without noise or movers, every step does what the plan asked


def test_the_baselines_of_interruptible_plans_continue_and_replan_on_deviation():
    from training.evaluation import baselines, evaluate

    assert list(baselines(ExperimentConfig(env="maze"))) == ["reactive", "short", "medium", "long"]
    methods = baselines(ExperimentConfig(env="maze", interrupt=True))
    assert list(methods) == ["reactive", "short", "medium", "long", "short_replan", "medium_replan", "long_replan"]
    paper = MetaEnv(make_env("maze", EnvConfig(noise=0.2)), Wandering(), MetaConfig())
    env = interruptible("maze", noise=0.2)
    for option, name in ((1, "short"), (3, "long")):
        expected = evaluate(paper, lambda obs, option=option: option, 6, 0)
        got = evaluate(env, methods[name], 6, 0)
        assert got["returns"] == expected["returns"] and "mean_interruptions" not in got
    replan = evaluate(env, methods["long_replan"], 6, 0)
    assert replan["mean_interruptions"] > 0  # noise 0.2: plans deviate, and are replaced


def test_collisions_with_movers_are_counted_per_episode():
    from training.evaluation import evaluate

    world = EnvConfig(dynamics="moving")
    moving = MetaEnv(make_env("maze", world), Wandering(), MetaConfig())
    counted = {"collisions": 0}

    def count(_world, _action, _executed, info):
        counted["collisions"] += bool(info.get("collision"))

    moving.on_world_step = count
    result = evaluate(moving, lambda obs: 1, 10, 0)  # short plans from snapshots: some run into movers
    assert counted["collisions"] > 0 and result["mean_collisions"] == counted["collisions"] / 10
    static = evaluate(MetaEnv(make_env("maze"), Wandering(), MetaConfig()), lambda obs: 1, 3, 0)
    assert "mean_collisions" not in static


def test_a_moving_world_has_no_exact_oracle():
    from training.evaluation import has_oracle

    assert has_oracle(ExperimentConfig(env="maze")) and has_oracle(ExperimentConfig(env="maze", interrupt=True))
    assert not has_oracle(ExperimentConfig(env="maze", dynamics="moving"))

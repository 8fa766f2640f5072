"""The flat numpy update: SB3's PPO update within float32 rounding, and N meta-envs per rollout."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from stable_baselines3.common.logger import Logger

from tests.training.test_ppo_update import _Bandit
from training.artefacts import run_dir
from training.config import ConfigError, ExperimentConfig
from training.flat_update import FlatUpdate, FlatUpdateError
from training.ppo import PPO_OPTIMIZER, fast_ppo_update
from training.ppo_update import MetaPPO
from training.rollout_policy import RolloutPolicy
from training.vec_env import SEED_STRIDE, MetaVecEnv


def _model(seed: int = 0, **kwargs) -> MetaPPO:
    env = _Bandit()
    settings = dict(n_steps=256, batch_size=64, n_epochs=4, learning_rate=3e-3, seed=seed, device="cpu")
    model = MetaPPO(
        RolloutPolicy, env, **{**settings, **kwargs}, policy_kwargs={"optimizer_kwargs": dict(PPO_OPTIMIZER)}
    )
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def _learn(model: MetaPPO, steps: int) -> None:
    with fast_ppo_update():
        model.learn(total_timesteps=steps)


def _clipped_gradients(model: MetaPPO, flat: FlatUpdate | None) -> list[np.ndarray]:
    """The gradient each optimiser step receives (after the clip), as one flat vector per step."""
    record: list[np.ndarray] = []
    if flat is not None:
        adam = flat._adam

        def recorded(*args):
            record.append(flat.grad.copy())
            return adam(*args)

        flat._adam = recorded
        return record
    step = model.policy.optimizer.step

    def recorded_step(*args, **kwargs):
        record.append(np.concatenate([p.grad.numpy().ravel() for p in model.policy.parameters()]))
        return step(*args, **kwargs)

    model.policy.optimizer.step = recorded_step
    return record


def test_one_update_follows_sb3s_gradients_and_weights_within_rounding():
    exact = _model()  # each model seeds the global generators as it is made: make one, train it, then the other
    before = np.concatenate([p.detach().numpy().ravel() for p in exact.policy.parameters()]).copy()
    want = _clipped_gradients(exact, None)
    _learn(exact, 256)  # one rollout, one update of 4 epochs x 4 minibatches
    flat_model = _model()
    flat = FlatUpdate(flat_model)
    flat_model.flat = flat
    assert np.array_equal(before, flat.theta)
    have = _clipped_gradients(flat_model, flat)
    _learn(flat_model, 256)  # the same rollout: the same weights and seeds
    assert len(want) == len(have) == 16
    for a, b in zip(want, have, strict=True):  # the same minibatches: the same permutations were drawn
        assert np.allclose(a, b, rtol=1e-4, atol=1e-6), np.abs(a - b).max()
    after_exact = np.concatenate([p.detach().numpy().ravel() for p in exact.policy.parameters()])
    after_flat = np.concatenate([p.detach().numpy().ravel() for p in flat_model.policy.parameters()])
    assert np.array_equal(after_flat, flat.theta)  # the policy's parameters are the flat vector's views
    moved = np.abs(after_exact - before).max()
    assert moved > 1e-2  # the update did something, so the comparison below can fail
    assert np.abs(after_flat - after_exact).max() < 1e-3 * moved
    # the updates went beyond the clip range, so both branches of the clipped objective were exercised
    buffer = exact.rollout_buffer
    with torch.no_grad():
        _, log_prob, _ = exact.policy.evaluate_actions(
            torch.as_tensor(buffer.observations.reshape(256, -1)), torch.as_tensor(buffer.actions.reshape(256))
        )
    ratio = torch.exp(log_prob - torch.as_tensor(buffer.log_probs.reshape(256)))
    assert float(((ratio - 1).abs() > exact.clip_range(1.0)).float().mean()) > 0.05


def test_the_update_is_deterministic_and_detaches_into_separate_tensors():
    models = []
    for _ in range(2):  # made and trained in turn (a model seeds the global generators as it is made)
        model = _model(seed=3)
        models.append(model)
        model.flat = FlatUpdate(model)
        _learn(model, 512)
        model.flat.detach()
    a, b = (m.policy.state_dict() for m in models)
    assert all(torch.equal(a[k], b[k]) for k in a)
    storages = {p.untyped_storage().data_ptr() for p in models[0].policy.parameters()}
    assert len(storages) == len(list(models[0].policy.parameters()))


@pytest.mark.parametrize("setting", [{"ent_coef": 0.01}, {"clip_range_vf": 0.2}, {"target_kl": 0.05}])
def test_settings_the_flat_update_does_not_compute_are_refused(setting):
    with pytest.raises(FlatUpdateError, match="update=exact"):
        FlatUpdate(_model(**setting))


def test_the_vec_env_seeds_its_envs_apart_and_resets_each_on_its_own():
    envs = [_Bandit(), _Bandit(), _Bandit()]
    vec = MetaVecEnv(envs)
    assert vec.seed(5) == [5, 5 + SEED_STRIDE, 5 + 2 * SEED_STRIDE]
    obs = vec.reset()
    assert obs.shape == (3, 7) and obs.dtype == np.float32
    twin = _Bandit()
    first, _ = twin.reset(seed=5 + SEED_STRIDE)
    assert np.array_equal(obs[1], first)  # env 1 started from its own seed
    assert not np.array_equal(obs[0], obs[1])
    for _ in range(5):
        obs, rewards, dones, infos = vec.step(np.array([0, 1, 2]))
        assert rewards.dtype == np.float32 and len(infos) == 3
    assert dones.tolist() == [True, True, True]  # 5-step episodes, reset automatically
    assert all("terminal_observation" in info and info["TimeLimit.truncated"] is False for info in infos)
    assert vec.get_attr("_t") == [0, 0, 0]
    with pytest.raises(ValueError, match="at least one env"):
        MetaVecEnv([])


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"n_envs": 0}, "n_envs must be a positive integer"),
        ({"n_envs": 3}, "n_envs must divide n_steps"),
        ({"n_envs": 2, "joint_training": True}, "joint_training trains on one meta-env"),
        ({"update": "fast"}, "update must be one of exact, flat"),
        ({"update": "flat", "ent_coef": 0.01}, "ent_coef must be 0"),
    ],
)
def test_bad_speed_settings_are_refused_by_name(changes, message):
    with pytest.raises(ConfigError, match=message):
        ExperimentConfig(env="maze", **changes)


def test_a_vectorised_flat_run_trains_reproducibly_under_its_own_tag(tmp_path):
    from training import pipeline
    from wtp_reactive import EnsembleNet, ReactiveEnsemble, spec_for
    from wtp_sim import make_env

    world = make_env("maze")
    torch.manual_seed(0)
    ensemble = ReactiveEnsemble(EnsembleNet(spec_for(world.observation_shapes(), world.action_space)))
    cfg = ExperimentConfig(env="maze", timesteps=2048, n_envs=4, update="flat")
    assert cfg.run_tag().endswith("_envs4_updflat")
    assert ExperimentConfig.from_dict(cfg.to_dict()) == cfg
    assert "n_envs" not in ExperimentConfig(env="maze").to_dict()  # the committed records' configs stay as they are
    weights = []
    for name in ("a", "b"):
        policy = pipeline.ensure_meta_policy(tmp_path / name, cfg, 0, ensemble).policy.state_dict()
        weights.append(policy)
    assert all(torch.equal(weights[0][k], weights[1][k]) for k in weights[0])
    train = json.loads((run_dir(tmp_path / "a", cfg, 0) / "train.json").read_text())
    assert train["timesteps"] == 2048 and train["curve"]["rows"]  # episodes of all four envs on the curve


def test_envs_sharing_a_memo_get_their_reactive_outputs_in_one_batch_as_one_call_each_would():
    from training import pipeline
    from wtp_reactive import EnsembleNet, ReactiveEnsemble, spec_for
    from wtp_sim import make_env

    world = make_env("navigation")  # an image and a state part: the batch stacks each
    torch.manual_seed(0)
    ensemble = ReactiveEnsemble(EnsembleNet(spec_for(world.observation_shapes(), world.action_space)))
    cfg = ExperimentConfig(env="navigation", n_envs=4)
    batched = MetaVecEnv(pipeline.training_meta_envs(cfg, ensemble))
    assert batched._shared is batched.envs[0].reactive
    from training.evaluation import memo_caches

    single = [pipeline.make_meta_env(cfg, ensemble, **memo_caches(cfg)) for _ in range(4)]  # own memos: each on its own
    alone = MetaVecEnv(single)
    assert alone._shared is None
    batched.seed(7)
    alone.seed(7)
    obs_a, obs_b = batched.reset(), alone.reset()
    assert np.allclose(obs_a, obs_b, atol=1e-6)
    rng = np.random.default_rng(0)
    for _ in range(60):  # through episode ends (automatic resets) at the 250-step limit or the goal
        actions = rng.integers(0, 4, size=4)
        obs_a, rew_a, done_a, info_a = batched.step(actions)
        obs_b, rew_b, done_b, info_b = alone.step(actions)
        assert np.allclose(obs_a, obs_b, atol=1e-5) and np.array_equal(rew_a, rew_b)
        assert np.array_equal(done_a, done_b)
        assert [i["decision"].option for i in info_a] == [i["decision"].option for i in info_b]
    cache = batched.envs[0].reactive
    assert cache.hits + cache.misses == sum(e.reactive.hits + e.reactive.misses for e in single)
    assert cache.misses < sum(e.reactive.misses for e in single)  # the four start alike: computed once

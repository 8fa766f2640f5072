"""The ensemble: batched members equal separate members, both uncertainty scores, BC, the model file."""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from wtp_reactive import (
    BCConfig,
    EnsembleNet,
    EnsembleSpec,
    ModelFileError,
    ReactiveEnsemble,
    disagreement,
    entropy,
    load_ensemble,
    save_ensemble,
    spec_for,
    train_behaviour_cloning,
)
from wtp_reactive.assembly import ObservationAssembler
from wtp_sim.interface.records import ReactiveOutput

SPECS = [
    EnsembleSpec("vector", (("vector", (12,)),), 4, members=4, hidden=32),
    EnsembleSpec("image", (("grid", (3, 9, 9)),), 4, members=4, hidden=32),
    EnsembleSpec(
        "image_cont",
        (("front", (3, 16, 16)), ("side", (3, 16, 16)), ("vector", (5,))),
        2,
        head="regression",
        action_bound=(0.5, 0.25),
        members=4,
        conv_channels=(4, 8, 8),
    ),
]


def sample(spec: EnsembleSpec, batch: int, per_member: bool = False, seed: int = 0):
    generator = torch.Generator().manual_seed(seed)
    lead = (spec.members, batch) if per_member else (batch,)
    parts = {name: torch.rand(*lead, *shape, generator=generator) for name, shape in spec.inputs}
    return parts if not spec.single_input else parts[spec.inputs[0][0]]


def member_forward(net: EnsembleNet, i: int, obs) -> torch.Tensor:
    """Member i computed on its own, with plain torch ops on its slice of the parameters."""
    spec = net.spec
    parts = obs if isinstance(obs, dict) else {spec.inputs[0][0]: obs}
    if spec.architecture == "vector":
        x = parts["vector"]
    elif spec.architecture == "image":
        conv = net.conv
        w, b = conv.weight[16 * i : 16 * (i + 1)], conv.bias[16 * i : 16 * (i + 1)]
        x = torch.max_pool2d(torch.relu(torch.nn.functional.conv2d(parts["grid"], w, b)), 2).flatten(1)
    else:
        x = torch.cat([parts[n] for n, _ in spec.image_inputs], dim=1)
        for conv in net.convs[i]:  # member i's own convolutions
            w, b = conv.weight.contiguous(), conv.bias
            x = torch.max_pool2d(torch.relu(torch.nn.functional.conv2d(x, w, b, padding=1)), 2)
        x = torch.nn.functional.adaptive_avg_pool2d(x, 8).flatten(1)
        x = torch.cat([x, parts["vector"]], dim=1)
    for k, layer in enumerate(net.fc):
        x = x @ layer.weight[i] + layer.bias[i, 0]
        if k < len(net.fc) - 1:
            x = torch.relu(x)
    return torch.tanh(x) * net.bound if spec.head == "regression" else x


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.architecture)
def test_batched_forward_equals_each_member_alone(spec):
    torch.manual_seed(0)
    net = EnsembleNet(spec)
    obs = sample(spec, 5)
    out = net(obs)
    assert out.shape == (4, 5, spec.action_dim)
    for i in range(4):
        torch.testing.assert_close(out[i], member_forward(net, i, obs), rtol=1e-5, atol=1e-5)
    per_member = sample(spec, 5, per_member=True, seed=1)  # member i sees its own batch
    out = net(per_member)
    for i in range(4):
        mine = {k: v[i] for k, v in per_member.items()} if isinstance(per_member, dict) else per_member[i]
        torch.testing.assert_close(out[i], member_forward(net, i, mine), rtol=1e-5, atol=1e-5)


def test_members_start_different():
    net = EnsembleNet(SPECS[0])
    w = net.fc[0].weight
    assert not torch.allclose(w[0], w[1])


def test_categorical_uncertainty_is_the_entropy_of_the_mean_distribution():
    probs = torch.tensor([[0.25, 0.25, 0.25, 0.25], [1.0, 0.0, 0.0, 0.0]])
    torch.testing.assert_close(entropy(probs), torch.tensor([math.log(4), 0.0]))
    ensemble = ReactiveEnsemble(EnsembleNet(SPECS[0]))
    with torch.no_grad():  # make every member output the same logits -> agreement, entropy of that softmax
        for layer in ensemble.net.fc:
            layer.weight.copy_(layer.weight[0:1].expand_as(layer.weight))
            layer.bias.copy_(layer.bias[0:1].expand_as(layer.bias))
    obs = np.random.default_rng(0).random((3, 12), dtype=np.float32)
    actions, u = ensemble.predict(obs)
    logits = ensemble.net(torch.as_tensor(obs))[0]
    expected = entropy(torch.softmax(logits, -1)).detach().numpy()
    np.testing.assert_allclose(u, expected, rtol=1e-5)
    np.testing.assert_array_equal(actions, logits.argmax(-1).numpy())
    assert ensemble.uncertainty_scale == pytest.approx(math.log(4))
    assert 0.0 <= u.min() and u.max() <= ensemble.uncertainty_scale + 1e-9


def test_regression_action_is_the_mean_and_uncertainty_the_summed_variance():
    spec = SPECS[2]
    torch.manual_seed(3)
    ensemble = ReactiveEnsemble(EnsembleNet(spec))
    obs = {k: v.numpy() for k, v in sample(spec, 6).items()}
    actions, u = ensemble.predict(obs)
    means = ensemble.net({k: torch.as_tensor(v) for k, v in obs.items()}).detach()
    np.testing.assert_allclose(actions, means.mean(0).numpy(), rtol=1e-6)
    expected = ((means - means.mean(0)) ** 2).mean(0).sum(-1).numpy()  # population variance over members
    np.testing.assert_allclose(u, expected, rtol=1e-5, atol=1e-9)
    np.testing.assert_allclose(disagreement(means).numpy(), expected, rtol=1e-5, atol=1e-9)
    assert np.all(np.abs(actions) <= np.array(spec.action_bound) + 1e-6)
    assert ensemble.uncertainty_scale == pytest.approx(0.5**2 + 0.25**2)
    one = ensemble.act({k: v[0] for k, v in obs.items()})
    assert isinstance(one, ReactiveOutput) and isinstance(one.action, tuple) and len(one.action) == 2


def test_behaviour_cloning_fits_and_disagrees_off_distribution():
    rng = np.random.default_rng(0)
    spec = EnsembleSpec("vector", (("vector", (12,)),), 4, members=4, hidden=64)
    torch.manual_seed(1)
    net = EnsembleNet(spec)
    # In distribution: one-hot inputs in the first 4 dims; label = the hot index.
    labels = rng.integers(0, 4, 2000)
    obs = np.zeros((2000, 12), np.float32)
    obs[np.arange(2000), labels] = 1.0
    losses = train_behaviour_cloning(net, obs, labels, BCConfig(epochs=20), seed=0)
    assert losses[-1] < 0.1 * losses[0]
    ensemble = ReactiveEnsemble(net)
    actions, u_id = ensemble.predict(obs[:200])
    assert (actions == labels[:200]).mean() == 1.0
    novel = rng.normal(0, 3, (200, 12)).astype(np.float32)
    _, u_ood = ensemble.predict(novel)
    assert u_ood.mean() > 5 * u_id.mean()


def test_a_bootstrapped_member_learns_only_its_own_resample():
    """``BCConfig(bootstrap=True)``: member i is fit on ``member_samples``' row i (drawn first from the seed's generator).

    40 one-hot states with random labels, cloned to convergence: each member gets the states of its
    resample right and knows nothing of the others (their input weights never get a gradient), so
    the members disagree on training states, where the paper's ensemble (every member on every
    state) agrees.
    """
    from wtp_reactive.training import member_samples

    n, m = 40, 4
    labels = np.random.default_rng(0).integers(0, 4, n)
    obs = np.eye(n, dtype=np.float32)
    spec = EnsembleSpec("vector", (("vector", (n,)),), 4, members=m, hidden=64)
    uncertainty = {}
    for bootstrap in (False, True):
        torch.manual_seed(1)
        net = EnsembleNet(spec)
        train_behaviour_cloning(net, obs, labels, BCConfig(epochs=150, bootstrap=bootstrap), seed=3)
        uncertainty[bootstrap] = float(ReactiveEnsemble(net).predict(obs)[1].mean())
    samples = member_samples(n, m, torch.Generator().manual_seed(3)).numpy()
    with torch.no_grad():
        predicted = net(torch.as_tensor(obs)).argmax(-1).numpy()  # (M, N), the bootstrapped net
    for i in range(m):
        seen = np.zeros(n, dtype=bool)
        seen[samples[i]] = True
        assert 0.5 < seen.mean() < 0.8  # a resample holds about 63% of the states
        assert (predicted[i][seen] == labels[seen]).mean() == 1.0
        assert (predicted[i][~seen] == labels[~seen]).mean() < 0.7
    assert uncertainty[True] > 5 * uncertainty[False]  # measured 0.79 against 0.11 nats
    with pytest.raises(ValueError, match="bootstrap must be true or false"):
        from training.config import ExperimentConfig

        ExperimentConfig(env="maze", bootstrap="yes")  # type: ignore[arg-type]


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.architecture)
def test_randomized_priors_are_fixed_added_to_each_member_and_kept_in_the_model_file(spec, tmp_path):
    """``prior_scale`` (randomized prior functions): ``member_i(x) = f_i(x) + beta * p_i(x)`` before the head's squashing.

    The prior ``p`` never trains; the trainable part starts as the prior-free ensemble's of the same
    seed; the model file keeps both (and a prior-free spec's dict is as before the field existed).
    """
    beta = 3.0
    with_prior = dataclasses.replace(spec, prior_scale=beta)
    torch.manual_seed(1)
    plain = EnsembleNet(spec)
    torch.manual_seed(1)
    net = EnsembleNet(with_prior)
    assert net.prior is not None and plain.prior is None
    own = {k: v for k, v in net.state_dict().items() if not k.startswith("prior.")}
    assert own.keys() == plain.state_dict().keys()
    assert all(torch.equal(v, plain.state_dict()[k]) for k, v in own.items())
    assert not torch.equal(net.prior.fc[0].weight, net.fc[0].weight)  # a prior of its own draw
    obs = sample(spec, 6)
    with torch.no_grad():
        body = net.body(obs) + beta * net.prior.body(obs)
        expected = torch.tanh(body) * net.get_buffer("bound") if spec.head == "regression" else body
        torch.testing.assert_close(net(obs), expected)
    # BC moves the members' own weights and not the prior's.
    prior_before = {k: v.clone() for k, v in net.prior.state_dict().items()}
    numpy_obs = (
        {k: v.numpy() for k, v in sample(spec, 64).items()} if not spec.single_input else sample(spec, 64).numpy()
    )
    if spec.head == "categorical":
        targets = np.random.default_rng(0).integers(0, spec.action_dim, 64)
    else:
        targets = np.random.default_rng(0).uniform(-0.2, 0.2, (64, spec.action_dim)).astype(np.float32)
    train_behaviour_cloning(net, numpy_obs, targets, BCConfig(epochs=2, batch_size=16), seed=0)
    assert all(torch.equal(v, prior_before[k]) for k, v in net.prior.state_dict().items())
    assert not torch.equal(net.fc[0].weight, plain.fc[0].weight)
    # The model file carries the prior and its scale.
    save_ensemble(net, tmp_path / "prior.pt")
    loaded, _ = load_ensemble(tmp_path / "prior.pt")
    assert loaded.spec.prior_scale == beta and loaded.spec.to_dict()["prior_scale"] == beta
    assert "prior_scale" not in spec.to_dict()
    batch = {k: v.numpy() for k, v in obs.items()} if not spec.single_input else obs.numpy()
    for a, b in zip(loaded.predict(batch), ReactiveEnsemble(net).predict(batch), strict=True):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.architecture)
def test_a_unit_scaled_prior_has_unit_spread_on_its_calibration_states_and_keeps_its_gains_in_the_file(spec, tmp_path):
    """``prior_unit``: each member's prior is scaled once, before training, to standard deviation 1 over
    the calibration states; ``member_i(x) = f_i(x) + beta * g_i * p_i(x)``; the gains travel in the file."""
    beta = 3.0
    torch.manual_seed(1)
    raw = EnsembleNet(dataclasses.replace(spec, prior_scale=beta))
    torch.manual_seed(1)
    net = EnsembleNet(dataclasses.replace(spec, prior_scale=beta, prior_unit=True))
    assert torch.equal(net.get_buffer("prior_gain"), torch.ones(spec.members, 1, 1))  # raw until calibrated
    obs = sample(spec, 48)
    with torch.no_grad():
        torch.testing.assert_close(net(obs), raw(obs))  # the same draws: only the gains differ
        gains = net.calibrate_prior(obs)
        prior = net.prior.body(obs)
        spread = (prior * gains.view(-1, 1, 1)).flatten(1).std(dim=1)
        torch.testing.assert_close(spread, torch.ones(spec.members))
        assert not torch.allclose(prior.flatten(1).std(dim=1), torch.ones(spec.members))  # the raw one is not
        body = net.body(obs) + beta * gains.view(-1, 1, 1) * prior
        expected = torch.tanh(body) * net.get_buffer("bound") if spec.head == "regression" else body
        torch.testing.assert_close(net(obs), expected)
    save_ensemble(net, tmp_path / "unit.pt")
    loaded, _ = load_ensemble(tmp_path / "unit.pt")
    assert loaded.spec.prior_unit and loaded.spec.to_dict()["prior_unit"] is True
    assert "prior_unit" not in dataclasses.replace(spec, prior_scale=beta).to_dict()
    batch = {k: v.numpy() for k, v in obs.items()} if not spec.single_input else obs.numpy()
    for a, b in zip(loaded.predict(batch), ReactiveEnsemble(net).predict(batch), strict=True):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="calibrate_prior needs an ensemble with prior_unit true"):
        raw.calibrate_prior(obs)


def test_pretraining_calibrates_a_unit_scaled_prior_on_the_first_training_states():
    from training.config import ExperimentConfig
    from training.demonstrations import PRIOR_CALIBRATION_STATES, Expert, collect_demonstrations, pretrain_ensemble
    from wtp_sim import make_env

    cfg = ExperimentConfig(env="maze", prior=3.0, prior_unit=True)
    env = make_env("maze")
    demos = collect_demonstrations(env, list(env.in_distribution_tasks), 2400, 0, cfg.demo_deviation, Expert())
    net, _ = pretrain_ensemble(env, demos, seed=0, bc=BCConfig(epochs=1), prior_scale=3.0, prior_unit=True)
    tensors = ReactiveEnsemble(net).tensors
    with torch.no_grad():
        gains = net.get_buffer("prior_gain")
        first = net.prior.body(tensors({k: v[:PRIOR_CALIBRATION_STATES] for k, v in demos.observations.items()}))
        every = net.prior.body(tensors(demos.observations))
    torch.testing.assert_close((first * gains).flatten(1).std(dim=1), torch.ones(net.spec.members))
    assert len(demos) > PRIOR_CALIBRATION_STATES and not torch.allclose(
        (every * gains).flatten(1).std(dim=1), torch.ones(net.spec.members), atol=1e-4, rtol=0
    )  # the first states, not all of them
    assert cfg.ensemble_tag(1).endswith("_m4_prior3u_seed1") and "prior3u" in cfg.run_tag()


def test_bad_prior_settings_are_refused_with_the_valid_range():
    with pytest.raises(ValueError, match="prior_scale must be a finite number >= 0"):
        EnsembleSpec("vector", (("vector", (3,)),), 4, prior_scale=-1.0)
    with pytest.raises(ValueError, match="prior_scale must be a finite number >= 0"):
        EnsembleSpec("vector", (("vector", (3,)),), 4, prior_scale=float("nan"))
    from training.config import ConfigError, ExperimentConfig

    for bad in (-0.5, 1000.0, True, "3"):
        with pytest.raises(ConfigError, match=r"prior must be a number in \[0, 100\]"):
            ExperimentConfig(env="maze", prior=bad)  # type: ignore[arg-type]
    cfg = ExperimentConfig(env="maze", prior=3.0)
    assert cfg.ensemble_tag(2).endswith("_m4_prior3_seed2") and "prior3" in cfg.run_tag()
    assert "prior" not in ExperimentConfig(env="maze").to_dict() and cfg.to_dict()["prior"] == 3.0
    assert "prior_unit" not in cfg.to_dict()
    for bad in ({"prior_unit": True}, {"prior": 3.0, "prior_unit": "yes"}):
        with pytest.raises(ConfigError, match="prior_unit must be true or false, and true needs prior > 0"):
            ExperimentConfig(env="maze", **bad)  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="true needs prior_scale > 0"):
        EnsembleSpec("vector", (("vector", (3,)),), 4, prior_unit=True)


def test_regression_cloning_fits_with_mse_and_disagrees_off_distribution():
    rng = np.random.default_rng(0)
    spec = EnsembleSpec(
        "image_cont", (("arena", (1, 16, 16)),), 2, head="regression", action_bound=(1.0, 1.0), conv_channels=(4, 8, 8)
    )
    torch.manual_seed(2)
    net = EnsembleNet(spec)
    # In distribution: one bright pixel in the top-left quarter; target = its (row, col) in [-0.5, 0.5].
    cells = rng.integers(0, 8, (1500, 2))
    images = np.zeros((1500, 1, 16, 16), np.float32)
    images[np.arange(1500), 0, cells[:, 0], cells[:, 1]] = 1.0
    targets = (cells / 7.0 - 0.5).astype(np.float32)
    losses = train_behaviour_cloning(net, images, targets, BCConfig(epochs=15), seed=0)
    assert losses[-1] < 0.2 * losses[0]
    ensemble = ReactiveEnsemble(net)
    _, u_id = ensemble.predict(images[:200])
    novel = rng.random((200, 1, 16, 16)).astype(np.float32)
    _, u_ood = ensemble.predict(novel)
    assert u_ood.mean() > 3 * u_id.mean()


def test_model_file_round_trip_keeps_the_uncertainty_scale_and_errors_are_clear(tmp_path):
    net = EnsembleNet(SPECS[2])
    path = tmp_path / "ens.pt"
    save_ensemble(net, path, {"env": "test"})
    loaded, meta = load_ensemble(path)
    assert (
        meta == {"env": "test"} and loaded.spec == net.spec and loaded.uncertainty_scale == net.spec.uncertainty_scale
    )
    obs = {k: v.numpy() for k, v in sample(SPECS[2], 2).items()}
    np.testing.assert_array_equal(loaded.predict(obs)[1], ReactiveEnsemble(net).predict(obs)[1])
    assert [p.name for p in tmp_path.iterdir()] == ["ens.pt"]  # no temporary left behind
    with pytest.raises(ModelFileError, match="not found"):
        load_ensemble(tmp_path / "missing.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ModelFileError, match="corrupt or unreadable"):
        load_ensemble(corrupt)
    with pytest.raises(ValueError, match="observation lacks the part 'side'"):
        loaded.predict({"front": obs["front"], "vector": obs["vector"]})
    with pytest.raises(ValueError, match="must have shape"):
        loaded.predict({**obs, "vector": np.zeros((2, 4), np.float32)})


def test_first_format_files_still_load(tmp_path):
    """Ensembles written before named inputs (format 1): one unnamed input, categorical head."""
    net = EnsembleNet(SPECS[1])
    payload = {
        "format": "wtp-reactive-ensemble/1",
        "spec": {"architecture": "image", "observation_shape": [3, 9, 9], "num_actions": 4, "members": 4, "hidden": 32},
        "state_dict": net.state_dict(),
        "metadata": {},
    }
    torch.save(payload, tmp_path / "old.pt")
    loaded, _ = load_ensemble(tmp_path / "old.pt")
    obs = np.random.default_rng(0).random((2, 3, 9, 9), dtype=np.float32)
    np.testing.assert_array_equal(loaded.predict(obs)[1], ReactiveEnsemble(net).predict(obs)[1])
    assert loaded.uncertainty_scale == pytest.approx(math.log(4))


def test_the_paper_architecture_is_chosen_from_the_spaces():
    discrete = gym.spaces.Discrete(4)
    assert spec_for({"vector": (108,)}, discrete).architecture == "vector"
    assert spec_for({"grid": (3, 11, 11)}, discrete).architecture == "image"
    box = gym.spaces.Box(-0.05, 0.05, (2,))
    spec = spec_for({"arena": (3, 64, 64)}, box)
    assert (spec.architecture, spec.head) == ("image_cont", "regression")
    assert spec.action_bound == pytest.approx((0.05, 0.05))


def test_bad_spec_is_refused():
    with pytest.raises(ValueError, match="architecture must be one of"):
        EnsembleSpec("transformer", (("vector", (3,)),), 4)
    with pytest.raises(ValueError, match="regression head needs 2 positive action bounds"):
        EnsembleSpec("image_cont", (("a", (3, 8, 8)),), 2, head="regression")
    with pytest.raises(ValueError, match="share one image size"):
        EnsembleSpec("image_cont", (("a", (3, 8, 8)), ("b", (3, 9, 9))), 2, head="regression", action_bound=(1, 1))


def test_observations_are_assembled_from_parts_in_any_order_with_bounded_memory():
    assembler = ObservationAssembler(capacity=2)
    image = np.ones((3, 4, 4), np.float32)
    assert assembler.add_image(10, "front", image) is None
    assert assembler.add_observation(10, 0, 5, ("front", "side"), np.arange(3, dtype=np.float32)) is None
    done = assembler.add_image(10, "side", 2 * image)
    assert done is not None and (done.episode, done.step, done.stamp_ns) == (0, 5, 10)
    assert set(done.parts) == {"front", "side", "vector"} and done.parts["side"][0, 0, 0] == 2.0
    for stamp in (20, 30, 40):  # incomplete ones: the oldest is dropped past capacity
        assembler.add_image(stamp, "front", image)
    assert assembler.dropped == 1
    vector_only = assembler.add_observation(50, 1, 0, (), np.arange(2, dtype=np.float32))
    assert vector_only is not None and set(vector_only.parts) == {"vector"}


def test_an_authenticated_assembly_uses_only_the_images_its_observation_lists():
    """With digests, an image whose digest is not listed is refused whether it comes before or after the
    Observation; without, the latest image of a camera is used."""
    from wtp_reactive.assembly import ObservationAssembler

    genuine, forged = np.ones((1, 2, 2), np.float32), np.zeros((1, 2, 2), np.float32)
    assembler = ObservationAssembler()
    assert assembler.add_image(7, "grid", forged, b"F" * 32) is None  # first: a candidate
    assert assembler.add_observation(7, 0, 3, ("grid",), np.zeros(0, np.float32), (b"G" * 32,)) is None
    assert assembler.add_image(7, "grid", forged, b"X" * 32) is None and assembler.refused == 1  # after: refused
    done = assembler.add_image(7, "grid", genuine, b"G" * 32)
    assert done is not None and done.parts["grid"] is genuine and assembler.refused == 2
    with pytest.raises(ValueError, match="2 image digests for 1 cameras"):
        assembler.add_observation(8, 0, 4, ("grid",), np.zeros(0, np.float32), (b"G" * 32, b"H" * 32))
    plain = ObservationAssembler()
    plain.add_image(9, "grid", forged)
    plain.add_image(9, "grid", genuine)
    done = plain.add_observation(9, 0, 5, ("grid",), np.zeros(0, np.float32))
    assert done is not None and done.parts["grid"] is genuine and plain.refused == 0

"""The ensemble: batched members equal separate members, the uncertainty score, BC, the model file."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from wtp_reactive import (
    BCConfig,
    EnsembleNet,
    EnsembleSpec,
    ModelFileError,
    ReactiveEnsemble,
    entropy,
    load_ensemble,
    save_ensemble,
    train_behaviour_cloning,
)

SPECS = [
    EnsembleSpec("vector", (12,), 4, members=4, hidden=32),
    EnsembleSpec("image", (3, 9, 9), 4, members=4, hidden=32),
]


def member_forward(net: EnsembleNet, i: int, obs: torch.Tensor) -> torch.Tensor:
    """Member i computed on its own, with plain torch ops on its slice of the parameters."""
    x = obs
    if net.conv is not None:
        c = net.spec.observation_shape[0]
        w = net.conv.weight[16 * i : 16 * (i + 1)]
        b = net.conv.bias[16 * i : 16 * (i + 1)]
        x = torch.max_pool2d(torch.relu(torch.nn.functional.conv2d(x, w, b)), 2).reshape(len(obs), -1)
        assert w.shape[1] == c
    for k, layer in enumerate(net.fc):
        x = x @ layer.weight[i] + layer.bias[i, 0]
        if k < len(net.fc) - 1:
            x = torch.relu(x)
    return x


@pytest.mark.parametrize("spec", SPECS, ids=lambda s: s.architecture)
def test_batched_forward_equals_each_member_alone(spec):
    torch.manual_seed(0)
    net = EnsembleNet(spec)
    obs = torch.rand(5, *spec.observation_shape)
    logits = net(obs)
    assert logits.shape == (4, 5, 4)
    for i in range(4):
        torch.testing.assert_close(logits[i], member_forward(net, i, obs), rtol=1e-5, atol=1e-5)
    # Per-member inputs: member i sees its own batch.
    per_member = torch.rand(4, 5, *spec.observation_shape)
    out = net(per_member)
    for i in range(4):
        torch.testing.assert_close(out[i], member_forward(net, i, per_member[i]), rtol=1e-5, atol=1e-5)


def test_members_start_different():
    net = EnsembleNet(SPECS[0])
    w = net.fc[0].weight
    assert not torch.allclose(w[0], w[1])


def test_uncertainty_is_entropy_of_the_mean_distribution():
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
    assert 0.0 <= u.min() and u.max() <= ensemble.max_uncertainty + 1e-9


def test_behaviour_cloning_fits_and_disagrees_off_distribution():
    rng = np.random.default_rng(0)
    spec = EnsembleSpec("vector", (12,), 4, members=4, hidden=64)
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


def test_model_file_round_trip_and_errors(tmp_path):
    net = EnsembleNet(SPECS[1])
    path = tmp_path / "ens.pt"
    save_ensemble(net, path, {"env": "maze"})
    loaded, meta = load_ensemble(path)
    assert meta == {"env": "maze"} and loaded.spec == net.spec
    obs = np.random.default_rng(0).random((2, 3, 9, 9), dtype=np.float32)
    np.testing.assert_array_equal(loaded.predict(obs)[1], ReactiveEnsemble(net).predict(obs)[1])
    assert [p.name for p in tmp_path.iterdir()] == ["ens.pt"]  # no temporary left behind
    with pytest.raises(ModelFileError, match="not found"):
        load_ensemble(tmp_path / "missing.pt")
    corrupt = tmp_path / "corrupt.pt"
    corrupt.write_bytes(path.read_bytes()[:100])
    with pytest.raises(ModelFileError, match="corrupt or unreadable"):
        load_ensemble(corrupt)
    with pytest.raises(ValueError, match="observation batch must have shape"):
        loaded.predict(np.zeros((1, 12), np.float32))


def test_bad_spec_is_refused():
    with pytest.raises(ValueError, match="architecture must be one of"):
        EnsembleSpec("transformer", (3,), 4)

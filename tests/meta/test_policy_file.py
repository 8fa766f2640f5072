"""The meta-policy file: tensors and JSON only, so a crafted file never runs code when loaded."""

from __future__ import annotations

import base64
import json
import pickle
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch
from stable_baselines3 import PPO

from wtp_meta.arbiter import MetaPolicyFileError, load_meta_policy, save_meta_policy
from wtp_meta.mdp import MetaConfig, MetaEnv
from wtp_reactive import EnsembleNet, ReactiveEnsemble, spec_for
from wtp_sim import make_env

ROOT = Path(__file__).resolve().parents[2]


class Payload:
    """Unpickling this creates a marker file: proof that a loader ran code from the file."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.write_text, (self.marker, "code ran"))


@pytest.fixture(scope="module")
def model():
    world = make_env("maze")
    torch.manual_seed(0)
    net = EnsembleNet(spec_for(world.observation_shapes(), world.action_space))
    return PPO("MlpPolicy", MetaEnv(world, ReactiveEnsemble(net), MetaConfig()), seed=4, device="cpu")


def observations(n: int = 20) -> np.ndarray:
    return np.random.default_rng(0).uniform(0, 1.5, (n, 24)).astype(np.float32)


def same_choices(a, b) -> bool:
    return all(
        int(a.predict(o, deterministic=True)[0]) == int(b.predict(o, deterministic=True)[0]) for o in observations()
    )


def test_round_trip_chooses_exactly_as_the_trained_policy(model, tmp_path):
    save_meta_policy(model.policy, tmp_path / "meta_policy.pt", {"env": "maze", "seed": 4})
    loaded = load_meta_policy(tmp_path / "meta_policy.pt")
    assert same_choices(loaded, model) and loaded.metadata == {"env": "maze", "seed": 4}
    assert tuple(loaded.observation_space.shape) == (24,)
    for o in observations(5):
        logits = model.policy.get_distribution(model.policy.obs_to_tensor(o)[0]).distribution.logits
        mine = loaded.policy.get_distribution(loaded.policy.obs_to_tensor(o)[0]).distribution.logits
        assert torch.equal(logits, mine)


def test_the_direct_greedy_path_chooses_as_sb3_predict_bit_for_bit(model, tmp_path):
    save_meta_policy(model.policy, tmp_path / "meta_policy.pt", {})
    loaded = load_meta_policy(tmp_path / "meta_policy.pt")
    many = np.random.default_rng(1).uniform(0, 3.0, (2000, 24)).astype(np.float32)
    for o in many:  # an untrained policy: nearly equal logits everywhere, the hardest case for argmax
        mine, sb3 = loaded.predict(o, deterministic=True)[0], loaded.policy.predict(o, deterministic=True)[0]
        assert mine == sb3 and mine.shape == sb3.shape == () and mine.dtype == sb3.dtype
    with torch.no_grad():
        loaded.policy.action_net.weight.zero_()
        loaded.policy.action_net.bias.zero_()  # every logit equal: both take the first option
    assert all(
        loaded.predict(o, deterministic=True)[0] == 0 == loaded.policy.predict(o, deterministic=True)[0]
        for o in many[:5]
    )
    assert loaded.predict(many[:7], deterministic=True)[0].shape == (7,)  # a batch goes to SB3
    with pytest.raises(ValueError, match="observation"):
        loaded.predict(np.zeros(23, dtype=np.float32), deterministic=True)  # SB3's own words for a wrong shape


def test_a_legacy_sb3_zip_is_read_without_unpickling(model, tmp_path):
    model.save(tmp_path / "meta_policy.zip")
    assert same_choices(load_meta_policy(tmp_path / "meta_policy.zip"), model)


def crafted_zip(model, tmp_path: Path, marker: Path, replace: str | None) -> Path:
    """A real PPO zip with the payload pickled into its data entry (as a new field, or replacing one)."""
    model.save(tmp_path / "real.zip")
    path = tmp_path / f"crafted_{replace or 'extra'}.zip"
    with zipfile.ZipFile(tmp_path / "real.zip") as src, zipfile.ZipFile(path, "w") as dst:
        for item in src.infolist():
            data = src.read(item.filename)
            if item.filename == "data":
                fields = json.loads(data)
                entry = {
                    ":type:": "<class 'object'>",
                    ":serialized:": base64.b64encode(pickle.dumps(Payload(marker))).decode(),
                }
                fields[replace or "payload"] = entry
                data = json.dumps(fields).encode()
            dst.writestr(item, data)
    return path


def test_a_crafted_zip_runs_no_code(model, tmp_path):
    marker = tmp_path / "marker"
    extra = crafted_zip(model, tmp_path, marker, None)
    PPO.load(extra, device="cpu")  # what SB3 does: the payload runs ...
    assert marker.exists()
    marker.unlink()
    with pytest.raises(MetaPolicyFileError, match=r"unexpected fields \['payload'\]"):
        load_meta_policy(extra)  # ... and what the project does: refused, nothing ran
    replaced = crafted_zip(model, tmp_path, marker, "observation_space")
    assert same_choices(load_meta_policy(replaced), model)  # the pickled field is never read
    assert not marker.exists()


def test_a_crafted_torch_file_and_other_files_are_refused(tmp_path):
    marker = tmp_path / "marker"
    torch.save({"format": "wtp-meta-policy/1", "payload": Payload(marker)}, tmp_path / "evil.pt")
    with pytest.raises(MetaPolicyFileError, match="corrupt or unreadable"):
        load_meta_policy(tmp_path / "evil.pt")
    assert not marker.exists()
    torch.save({"format": "something-else"}, tmp_path / "other.pt")
    with pytest.raises(MetaPolicyFileError, match="not a wtp meta-policy"):
        load_meta_policy(tmp_path / "other.pt")
    with zipfile.ZipFile(tmp_path / "odd.zip", "w") as archive:
        archive.writestr("data", "{}")
        archive.writestr("script.py", "print('hello')")
    with pytest.raises(MetaPolicyFileError, match="unexpected entries"):
        load_meta_policy(tmp_path / "odd.zip")
    with pytest.raises(MetaPolicyFileError, match="not found"):
        load_meta_policy(tmp_path / "missing.pt")


def test_the_commands_refuse_a_crafted_policy_without_running_it(model, tmp_path):
    marker = tmp_path / "marker"
    crafted = crafted_zip(model, tmp_path, marker, None)
    world = make_env("maze")
    ensemble = tmp_path / "ensemble.pt"
    from wtp_reactive import save_ensemble

    save_ensemble(EnsembleNet(spec_for(world.observation_shapes(), world.action_space)), ensemble)
    commands = [
        [sys.executable, "-m", "training", "evaluate", "--env", "maze", "--episodes", "1"],
        [sys.executable, "-m", "wtp_meta.bringup", "--env", "maze", "--mode", "composed"],
    ]
    for command in commands:
        result = subprocess.run(
            [*command, "--ensemble", str(ensemble), "--meta-policy", str(crafted)],
            capture_output=True,
            text=True,
            timeout=180,
            cwd=ROOT,
        )
        assert result.returncode == 2 and "refusing to read it" in result.stderr, result.stderr[-500:]
        assert not marker.exists()

"""bringup without ROS: the run it chooses (and says why), model checks before any node, the parameters."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from wtp_meta.arbiter import load_meta_policy
from wtp_meta.atomic import write_json
from wtp_meta.bringup import command as bringup
from wtp_meta.bringup import processes
from wtp_meta.bringup.artefacts import MANIFEST, ArtefactsError, Manifest, choose_run, untrained_artefacts
from wtp_meta.mdp import MetaConfig
from wtp_reactive import load_ensemble
from wtp_sim import EnvConfig

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    folder = tmp_path_factory.mktemp("artefacts")
    return {env: untrained_artefacts(folder, env, seed=3) for env in ("maze", "boxpush")}


@pytest.fixture
def no_graph(monkeypatch):
    """Fail the test if bringup starts any node, in either mode."""
    monkeypatch.setattr(bringup, "run_processes", lambda *a, **k: pytest.fail("the node processes were started"))
    monkeypatch.setattr(bringup, "run_composed_here", lambda *a, **k: pytest.fail("the composed graph was started"))


@pytest.mark.parametrize("mode", ["processes", "composed"])
def test_a_missing_ensemble_stops_bringup_before_any_node(files, no_graph, capsys, tmp_path, mode):
    missing = tmp_path / "nothing.pt"
    argv = [
        "--env",
        "maze",
        "--ensemble",
        str(missing),
        "--meta-policy",
        str(files["maze"].meta_policy),
        "--mode",
        mode,
    ]
    assert bringup.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"error: reactive ensemble file not found: {missing}"]


def test_corrupt_or_mismatched_models_stop_bringup(files, no_graph, capsys, tmp_path):
    corrupt = tmp_path / "meta_policy.pt"
    corrupt.write_bytes(b"PK not really")
    argv = ["--env", "maze", "--ensemble", str(files["maze"].ensemble), "--meta-policy", str(corrupt)]
    assert bringup.main(argv) == 2
    assert "corrupt or unreadable" in capsys.readouterr().err
    argv = ["--env", "maze", "--ensemble", str(files["boxpush"].ensemble), "--meta-policy", str(corrupt)]
    assert bringup.main(argv) == 2  # a boxpush ensemble does not fit maze observations
    assert "but maze has {'grid': (3, 11, 11)}" in capsys.readouterr().err
    assert bringup.main(["--env", "maze", "--artefacts", str(tmp_path / "empty")]) == 2
    assert "no run of maze with seed 0" in capsys.readouterr().err
    afile = tmp_path / "afile"
    afile.write_text("")
    argv = ["--env", "maze", "--ensemble", str(files["maze"].ensemble), "--meta-policy", str(files["maze"].meta_policy)]
    assert bringup.main([*argv, "--record-dir", str(afile / "bags")]) == 2  # refused before any node starts
    assert (
        capsys.readouterr().err.strip()
        == f"error: --record-dir {afile / 'bags'}: {afile} is a file, not a folder; give a folder for the bags"
    )
    assert bringup.main(["--env", "mars"]) == 2
    assert "unknown env 'mars'" in capsys.readouterr().err
    assert bringup.main(["--env", "maze", "--alpha", "-1", "--artefacts", str(tmp_path)]) == 2
    assert "alpha must be a finite number" in capsys.readouterr().err
    assert bringup.main(["--env", "maze", "--dynamics", "flying"]) == 2
    assert "dynamics must be one of static, moving; got 'flying'" in capsys.readouterr().err
    assert bringup.main(["--env", "boxpush", "--dynamics", "moving"]) == 2
    assert "boxpush has no moving obstacles (envs with them: doorkey, maze, navigation)" in capsys.readouterr().err


def test_the_command_exits_2_with_one_line(tmp_path):
    command = [sys.executable, "-m", "wtp_meta.bringup", "--env", "maze", "--ensemble", str(tmp_path / "x.pt")]
    command += ["--meta-policy", str(tmp_path / "y.pt")]
    result = subprocess.run(command, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert result.returncode == 2
    assert result.stderr.strip().splitlines()[-1] == f"error: reactive ensemble file not found: {tmp_path / 'x.pt'}"


def make_run(
    root: Path, tag: str, seed: int = 0, timesteps: int = 60_000, training=None, default=False, **meta
) -> Path:
    folder = root / "maze" / "runs" / tag / f"seed_{seed}"
    manifest = Manifest(
        env="maze",
        seed=seed,
        ensemble=f"../../../ensembles/{tag}.pt",
        meta_policy="meta_policy.pt",
        meta_config={**MetaConfig.for_env("maze", **meta).__dict__, "horizons": [2, 4, 6]},
        env_config={"noise": 0.0, "id_fraction": 0.5},
        training={"timesteps": timesteps, **(training or {})},
        default=default,
    )
    write_json(folder / MANIFEST, manifest.to_dict())
    for model in (folder / manifest.ensemble, folder / manifest.meta_policy):  # placeholders: chosen, not loaded
        model.parent.mkdir(parents=True, exist_ok=True)
        model.touch()
    return folder


def test_a_manifest_cannot_point_outside_the_artefacts_folder(tmp_path):
    root, elsewhere = tmp_path / "results", tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "x.pt").touch()
    for tag, path in (("absolute", str(elsewhere / "x.pt")), ("parent", "../../../../../elsewhere/x.pt")):
        folder = make_run(root, tag)
        manifest = json.loads((folder / MANIFEST).read_text())
        write_json(folder / MANIFEST, {**manifest, "ensemble": path})
        with pytest.raises(ArtefactsError, match="outside the artefacts folder"):
            choose_run(root, "maze", 0, MetaConfig(), EnvConfig())
        (folder / MANIFEST).unlink()
    folder = make_run(root, "link")  # a symlink inside the folder to a file outside it
    (folder / "meta_policy.pt").unlink()
    (folder / "meta_policy.pt").symlink_to(elsewhere / "x.pt")
    with pytest.raises(ArtefactsError, match="meta_policy 'meta_policy.pt' resolves to .*elsewhere"):
        choose_run(root, "maze", 0, MetaConfig(), EnvConfig())


def test_a_run_with_its_record_but_not_its_models_says_how_to_rederive_them(tmp_path):
    folder = make_run(tmp_path, "default", default=True)
    (folder / "meta_policy.pt").unlink()  # a fresh clone: records are committed, models are not
    with pytest.raises(ArtefactsError, match="the run's record is here but not its models .*'python -m training train"):
        choose_run(tmp_path, "maze", 0, MetaConfig(), EnvConfig())


def test_the_run_with_exactly_the_requested_settings_is_chosen_and_the_reason_given(tmp_path):
    make_run(tmp_path, "small", timesteps=100)
    default = make_run(tmp_path, "default")
    make_run(tmp_path, "alpha1", alpha=1.0)
    make_run(tmp_path, "other_seed", seed=1)
    found = choose_run(tmp_path, "maze", 0, MetaConfig(), EnvConfig())
    assert found.meta_policy == default / "meta_policy.pt" and "exact match" in found.source
    assert found.ensemble == default / "../../../ensembles/default.pt"
    assert (
        choose_run(tmp_path, "maze", 0, MetaConfig(alpha=1.0), EnvConfig()).meta_policy.parent.parent.name == "alpha1"
    )
    assert (
        choose_run(tmp_path, "maze", 0, MetaConfig(), EnvConfig(), timesteps=100).meta_policy.parent.parent.name
        == "small"
    )
    # Only the planning-cost mode differs: the alpha-trained policy is used, and the reason says so.
    latency = choose_run(tmp_path, "maze", 0, MetaConfig(planning_cost="latency"), EnvConfig())
    assert latency.meta_policy.parent.parent.name == "default" and "differs only in planning_cost" in latency.source
    with pytest.raises(
        ArtefactsError, match="matches the requested settings: .* differs in history 4 \\(requested 2\\)"
    ):
        choose_run(tmp_path, "maze", 0, MetaConfig(history=2), EnvConfig())
    (tmp_path / "maze" / "runs" / "junk" / "seed_0").mkdir(parents=True)  # a folder dropped there without a manifest
    (tmp_path / "maze" / "runs" / "junk" / "seed_0" / MANIFEST).write_text("{not json")
    assert choose_run(tmp_path, "maze", 0, MetaConfig(), EnvConfig()).meta_policy == default / "meta_policy.pt"


def write_manifest_as_training_does(root: Path, tag: str, meta: MetaConfig, dynamics: str = "static") -> Path:
    """A manifest as training/pipeline.py writes it: settings at their defaults are left out."""
    folder = root / "maze" / "runs" / tag / "seed_0"
    env_config = {"noise": 0.0, "id_fraction": 0.5, **({"dynamics": dynamics} if dynamics != "static" else {})}
    manifest = Manifest(
        "maze", 0, "e.pt", "meta_policy.pt", meta.resolved("maze").to_dict(), env_config, {"timesteps": 60_000}
    )
    write_json(folder / MANIFEST, manifest.to_dict())
    for model in (folder / "e.pt", folder / "meta_policy.pt"):
        model.touch()
    return folder


def test_settings_left_out_of_a_manifest_at_their_defaults_still_tell_runs_apart(tmp_path):
    """A blocking request must not get a policy trained with asynchronous planning, interruptible
    plans or movers (their manifests hold those settings; a default run's leaves them out)."""
    moving = {"dynamics": "moving"}
    runs = {
        "blocking": write_manifest_as_training_does(tmp_path, "a_blocking", MetaConfig(), **moving),
        "async": write_manifest_as_training_does(tmp_path, "a_async", MetaConfig(planning="async"), **moving),
        "interrupt": write_manifest_as_training_does(tmp_path, "a_interrupt", MetaConfig(interrupt=True), **moving),
        "static": write_manifest_as_training_does(tmp_path, "b_static", MetaConfig()),
    }
    for name, meta, world in [
        ("blocking", MetaConfig(), EnvConfig(dynamics="moving")),
        ("async", MetaConfig(planning="async"), EnvConfig(dynamics="moving")),
        ("interrupt", MetaConfig(interrupt=True), EnvConfig(dynamics="moving")),
        ("static", MetaConfig(), EnvConfig()),
    ]:
        found = choose_run(tmp_path, "maze", 0, meta, world)
        assert found.meta_policy == runs[name] / "meta_policy.pt", (name, found.source)
        assert "exact match" in found.source and "runs match" not in found.source


def test_among_matching_runs_the_default_run_of_the_canonical_folder_is_preferred(tmp_path):
    """A copy or an investigation below the results folder (sorted first by path) is not what bringup loads."""
    make_run(tmp_path / "a_investigation", "entropy", training={"ent_coef": 0.05})
    make_run(tmp_path / "a_investigation", "copy", default=True)
    make_run(tmp_path, "entropy", training={"ent_coef": 0.05})
    canonical = make_run(tmp_path, "reproduced", training={"ent_coef": 0.0}, default=True)
    found = choose_run(tmp_path, "maze", 0, MetaConfig(), EnvConfig())
    assert found.meta_policy == canonical / "meta_policy.pt"
    assert "4 runs match" in found.source and "a_investigation" in found.source
    # Without a default run, default PPO settings first, then the shallower folder.
    (canonical / MANIFEST).unlink()
    (tmp_path / "a_investigation" / "maze" / "runs" / "copy" / "seed_0" / MANIFEST).unlink()
    plain = make_run(tmp_path / "a_investigation", "plain")
    assert choose_run(tmp_path, "maze", 0, MetaConfig(), EnvConfig()).meta_policy == plain / "meta_policy.pt"


def test_node_parameters_come_from_the_node_configs():
    from wtp_meta.bringup.artefacts import Artefacts

    found = Artefacts(Path("e.pt"), Path("m.pt"), MetaConfig.for_env("maze"), EnvConfig(noise=0.1), "test")
    bring = bringup.BringupConfig(env="maze", episodes=3, seed=2)
    params = bringup.node_parameters(bring, found, found.meta_config, {"plan_timeout": 0.5})
    assert params["sim"] == {"env": "maze", "id_fraction": 0.5, "noise": 0.1, "dynamics": "static", "seed": 2}
    assert params["planner"]["dynamics"] == "static"
    assert params["arbiter"]["horizons"] == [2, 4, 6] and params["arbiter"]["plan_timeout"] == 0.5
    assert params["reactive"]["ensemble"] == "e.pt"
    assert not any("key" in name or "token" in name for node in params.values() for name in node)  # none to leak
    args = processes.ros_args({"env": "maze", "alpha": 0.5, "horizons": [2, 4, 6], "on": True, "record_dir": ""})
    assert args == ["--ros-args", "-p", "env:=maze", "-p", "alpha:=0.5", "-p", "horizons:=[2, 4, 6]", "-p", "on:=true"]


def test_summary_table():
    episode = {
        "episode": 0,
        "task": 3,
        "episode_return": -12.5,
        "steps": 10,
        "success": True,
        "option_counts": {"reactive": 4, "short": 1, "medium": 0, "long": 1},
        "fallbacks": 0,
        "complete": True,
    }
    table = bringup.summary_table([episode, {**episode, "episode": 1, "episode_return": -20.5, "success": False}])
    assert "| 0 | 3 | -12.50 | 10 | yes | 4 | 1 | 0 | 1 | 0 | complete |" in table
    assert "| mean of 2 complete |  | -16.50 | 10.0 | 50% |" in table


def test_the_summary_averages_complete_valid_episodes_only_and_says_why_the_others_are_not():
    """An episode lost to a sim kill (return 0 so far) or answered for another episode must not move the mean."""
    episode = {
        "episode": 0,
        "task": 3,
        "episode_return": -12.0,
        "steps": 10,
        "success": True,
        "option_counts": {"reactive": 4, "short": 1, "medium": 0, "long": 1},
        "fallbacks": 0,
        "complete": True,
        "invalid_reason": "",
    }
    lost = {**episode, "episode": 1, "episode_return": 0.0, "success": False, "complete": False}
    lost["invalid_reason"] = "the simulator was lost"
    hijacked = {**episode, "episode": 2, "episode_return": -100.0, "success": False}
    hijacked["invalid_reason"] = "the simulator answered with episode 424242"
    table = bringup.summary_table([episode, lost, hijacked])
    assert "| 1 | 3 | 0.00 | 10 | no | 4 | 1 | 0 | 1 | 0 | incomplete: the simulator was lost |" in table
    assert "| invalid: the simulator answered with episode 424242 |" in table
    assert "| mean of 1 complete |  | -12.00 | 10.0 | 100% |" in table
    assert table.splitlines()[-1].endswith("| 1 complete, 1 incomplete, 1 invalid |")
    only_lost = bringup.summary_table([lost])
    assert "| mean |  | n/a |" in only_lost and "1 incomplete" in only_lost


def test_untrained_artefacts_are_deterministic(tmp_path):
    a = untrained_artefacts(tmp_path / "a", "maze", seed=3)
    b = untrained_artefacts(tmp_path / "b", "maze", seed=3)
    ea, _ = load_ensemble(a.ensemble)
    eb, _ = load_ensemble(b.ensemble)
    obs = np.zeros((1, 3, 11, 11), np.float32)
    assert np.array_equal(ea.predict(obs)[1], eb.predict(obs)[1])
    pa, pb = load_meta_policy(a.meta_policy), load_meta_policy(b.meta_policy)
    for x, y in zip(pa.policy.parameters(), pb.policy.parameters(), strict=True):
        assert torch.equal(x, y)

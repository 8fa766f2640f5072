"""How well each recorded ensemble's uncertainty tells the states it does not know.

``python -m training.uncertainty_quality [--out results] [--envs maze,boxpush] [--write]`` reads
every ensemble record ``results/<env>/ensembles/<tag>.json``, loads the ensemble (the ``.pt``
beside it) and its demonstrations (``results/<env>/demos/``), and prints per ensemble
(:func:`training.demonstrations.uncertainty_quality`): the AUROC of the uncertainty for OOD states
against held-out ID states never seen in training and against all held-out ID states, and the share
of OOD states where the ensemble is wrong yet less uncertain than the median ID state. Behaviour
cloning records these under ``quality``; ``--write`` adds them to records that lack them
(atomically; nothing else in a record changes). Bulk that is missing is named, not
re-derived: ``python -m training experiment run ...`` or ``reproduce`` with ``--bulk`` makes it.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from training.demo_file import read_demonstrations
from training.demonstrations import uncertainty_quality
from training.ppo import set_single_thread
from wtp_meta.atomic import write_json
from wtp_reactive import load_ensemble
from wtp_sim import env_names, make_env


def rows(out: Path, envs: list[str], write: bool) -> list[dict]:
    found = []
    for env_name in envs:
        env = make_env(env_name)
        for record_path in sorted((out / env_name / "ensembles").glob("*.json")):
            record = json.loads(record_path.read_text())
            tag = record.get("ensemble_tag", record_path.stem)
            model = record_path.with_suffix(".pt")
            demos = out / env_name / "demos" / ("_".join(tag.split("_")[:3]) + ".npz")
            missing = [str(p) for p in (model, demos) if not p.exists()]
            if missing:
                found.append({"env": env_name, "ensemble": tag, "missing": missing})
                continue
            ensemble, _ = load_ensemble(model)
            splits = read_demonstrations(demos, env)
            quality = uncertainty_quality(ensemble, splits["train"], splits["held_out_id"], splits["held_out_ood"])
            if write and record.get("quality") != quality:
                write_json(record_path, {**record, "quality": quality})
            found.append({"env": env_name, "ensemble": tag, **quality})
        env.close()
    return found


def _cell(value) -> str:
    return "n/a" if value is None else f"{value:.3f}"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m training.uncertainty_quality", description=__doc__.split("\n\n")[0]
    )
    parser.add_argument("--out", type=Path, default=Path("results"), help="results folder (default: results)")
    parser.add_argument("--envs", default=",".join(env_names()), help="comma-separated env names (default: all)")
    parser.add_argument("--write", action="store_true", help="add the figures to the ensemble records that lack them")
    args = parser.parse_args(argv)
    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    unknown = [e for e in envs if e not in env_names()]
    if unknown:
        parser.error(f"unknown env {', '.join(unknown)}; valid: {', '.join(env_names())}")
    set_single_thread()
    print("| env | ensemble | AUROC unseen ID vs OOD | AUROC ID vs OOD | OOD confidently wrong |")
    print("|---|---|---|---|---|")
    for row in rows(args.out, envs, args.write):
        if "missing" in row:
            print(f"| {row['env']} | {row['ensemble']} | bulk missing: {', '.join(row['missing'])} | | |")
            continue
        print(
            f"| {row['env']} | {row['ensemble']} | {_cell(row['auroc_unseen_id_vs_ood'])} | "
            f"{_cell(row['auroc_id_vs_ood'])} | {_cell(row['confidently_wrong_ood'])} |"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())

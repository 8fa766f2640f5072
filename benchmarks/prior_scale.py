"""How large an ensemble's randomized priors are beside what its members learned (``--prior BETA`` runs).

Usage::

    .venv/bin/python benchmarks/prior_scale.py --env doorkey [--seeds 0,1,2] [--states 2000] [--prior-unit] [--out results]

For each seed's prior ensemble of the env's default demonstrations (``reproduce --prior BETA``
writes them; ``--beta`` names which), on the first ``--states`` training states and held-out
out-of-distribution states of the demonstrations: the trained part ``f`` of each member's
pre-head output and the prior part ``beta * p`` (``beta * g * p`` with the calibrated gains ``g`` of a
unit-scaled prior, ``--prior-unit``) (``wtp_reactive.ensemble.EnsembleNet``), each
as its mean absolute value and its standard deviation over the members (the spread that makes
the ensemble's disagreement), averaged over states and outputs. Prints a Markdown table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import torch

sys.path.append(str(Path(__file__).resolve().parents[1]))
from training.artefacts import demos_path, ensemble_path  # noqa: E402
from training.config import ExperimentConfig  # noqa: E402
from wtp_reactive import load_ensemble  # noqa: E402


def parts_of(demos: np.lib.npyio.NpzFile, split: str, states: int) -> dict[str, torch.Tensor]:
    """The named observation parts of one split's first ``states`` rows."""
    prefix = f"{split}_obs."
    return {key[len(prefix) :]: torch.as_tensor(demos[key][:states]) for key in demos.files if key.startswith(prefix)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env", default="doorkey")
    parser.add_argument("--seeds", default="0,1,2", help="comma-separated seeds")
    parser.add_argument("--beta", type=float, default=3.0, help="the runs' --prior")
    parser.add_argument("--prior-unit", action="store_true", help="the runs' --prior-unit true (unit-scaled priors)")
    parser.add_argument("--states", type=int, default=2000)
    parser.add_argument("--out", type=Path, default=Path("results"))
    args = parser.parse_args(argv)
    cfg = ExperimentConfig(env=args.env, prior=args.beta, prior_unit=args.prior_unit)
    demos = np.load(demos_path(args.out, cfg))
    print(f"# Randomized priors of {args.env} (beta {args.beta:g}), first {args.states} states per split\n")
    print("| seed | states | mean abs f | member std of f | mean abs beta*p | member std of beta*p |")
    print("|---|---|---|---|---|---|")
    for seed in (int(s) for s in args.seeds.split(",")):
        path = ensemble_path(args.out, cfg, seed)
        if not path.exists():
            unit = " --prior-unit true" if args.prior_unit else ""
            print(
                f"| {seed} | missing: {path} (python -m training reproduce --envs {args.env} --prior {args.beta:g}{unit}) |"
            )
            continue
        ensemble, _ = load_ensemble(path)
        net = ensemble.net
        if net.prior is None:
            raise SystemExit(f"{path} has no randomized prior (prior_scale 0)")
        for split in ("train", "held_out_ood"):
            parts = parts_of(demos, split, args.states)
            x = next(iter(parts.values())) if net.spec.single_input else parts
            with torch.no_grad():
                f = net.body(x)
                p = net.spec.prior_scale * net.prior.body(x)
                if net.spec.prior_unit:
                    p = p * net.get_buffer("prior_gain")
            row = (f.abs().mean(), f.std(0).mean(), p.abs().mean(), p.std(0).mean())
            print(f"| {seed} | {split} | " + " | ".join(f"{float(v):.3f}" for v in row) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

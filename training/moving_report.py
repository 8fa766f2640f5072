"""The ``moving`` experiment's report (issue 24): per moving env, the paper's meta-policy (whole plans),
the interrupting one, the fixed options and the fixed options that replan on deviation, in one
planning mode (``--planning blocking``, ``async`` or ``anchored``; one report per mode, and per monitor
deviation: ``--deviation plan`` writes ``moving/<planning>_devplan.*``). ``--dynamics static`` reports
the same comparison in the static world (``moving/static_<planning>.*``): the paper's meta-policy is then
Table 1's run, and the issue's check that interrupting does no worse than it reads off one table.

Outputs under ``--out``: ``moving/<planning>.json`` (per env and method: mean return with its 95% CI
over seeds, success rate, option shares, interruptions and collisions per episode, the seeds),
``moving/<planning>.md`` (the same as one table per env) and ``figures/moving_<planning>.png``
(mean returns with CIs). Pure functions of the records below ``out``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from training.aggregate import Report, finished_evaluations
from training.stats import OPTIONS, summarise_methods, title
from wtp_meta.atomic import write_json, write_text

ROWS: tuple[tuple[str, bool, str], ...] = (
    ("meta-policy, whole plans (the paper's)", False, "meta"),
    ("meta-policy, interruptible plans", True, "meta"),
    *((f"always {o}", False, o) for o in OPTIONS),
    *((f"{o}, replanning on deviation", True, f"{o}_replan") for o in OPTIONS[1:]),
)
"""Table rows: (label, the run's ``interrupt`` value, the method in its ``eval.json``)."""


def moving_results(report: Report) -> dict[str, Any]:
    """The ``moving/<planning>.json`` content."""
    planning = report.overrides.get("planning", "blocking")
    deviation = report.overrides.get("deviation", "step")
    dynamics = report.overrides.get("dynamics", "moving")
    data: dict[str, Any] = {
        **({"dynamics": dynamics} if dynamics != "moving" else {}),  # as deviation: the moving reports unchanged
        "planning": planning,
        **({"deviation": deviation} if deviation != "step" else {}),  # the reports made before it stay as they were
        "episodes_per_seed": report.episodes,
        "machine": report.machine,
        "envs": {},
    }
    for env in report.envs:
        summaries = {}
        for interrupt in report.experiment.values:
            evaluations = finished_evaluations(
                report.out, report.experiment.config(env, interrupt, report.overrides), report.seeds
            )
            if evaluations:
                summaries[interrupt] = (summarise_methods([e for _, e in evaluations]), [s for s, _ in evaluations])
        rows = {}
        for label, interrupt, method in ROWS:
            if interrupt not in summaries or method not in summaries[interrupt][0]:
                continue
            summary, seeds = summaries[interrupt]
            cell = summary[method]
            rows[label] = {
                "mean": cell["mean"],
                "ci95": cell["ci95"],
                "success_rate": cell["success_rate"],
                "option_pct": cell["option_pct"],
                "interruptions_per_episode": cell.get("mean_interruptions", 0.0),
                "collisions_per_episode": cell.get("mean_collisions", 0.0),
                "seeds": seeds,
            }
        data["envs"][env] = rows
    return data


def moving_table(data: dict[str, Any]) -> str:
    """One markdown table per env (``moving/<planning>.md``)."""
    parts = []
    for env, rows in data["envs"].items():
        if not rows:
            continue
        lines = [
            f"## {title(env)} ({_world(data)}{data['planning']} planning)",
            "",
            "| method | return [95% CI] | success | options %: reactive / short / medium / long "
            "| interruptions / episode | collisions / episode | seeds |",
            "|---|---|---|---|---|---|---|",
        ]
        for label, row in rows.items():
            lo, hi = row["ci95"]
            shares = " / ".join(f"{row['option_pct'][option]:.1f}" for option in OPTIONS)
            lines.append(
                f"| {label} | {row['mean']:.1f} [{lo:.1f}, {hi:.1f}] | {100 * row['success_rate']:.0f}% "
                f"| {shares} | {row['interruptions_per_episode']:.2f} "
                f"| {row['collisions_per_episode']:.2f} | {len(row['seeds'])} |"
            )
        parts.append("\n".join(lines))
    return "\n\n".join(parts) or "No finished run yet."


def moving_figure(data: dict[str, Any], out: Path, footer: str) -> Path:
    """Mean return with its 95% CI per method, one panel per env (``figures/moving_<planning>.png``)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from training.figures import finish_figure

    envs = [env for env, rows in data["envs"].items() if rows]
    fig, axes = plt.subplots(1, max(len(envs), 1), figsize=(5.0 * max(len(envs), 1), 3.8), squeeze=False)
    for column, env in enumerate(envs):
        ax = axes[0][column]
        rows = data["envs"][env]
        labels = list(rows)
        means = [rows[label]["mean"] for label in labels]
        errors = [
            [m - rows[label]["ci95"][0] for label, m in zip(labels, means, strict=True)],
            [rows[label]["ci95"][1] - m for label, m in zip(labels, means, strict=True)],
        ]
        ax.barh(range(len(labels)), means, xerr=errors, color="#7570b3")
        ax.set_yticks(range(len(labels)), labels, fontsize=7)
        ax.invert_yaxis()
        ax.set_xlabel("mean episode return")
        ax.set_title(f"{title(env)}, {setting(data)}", fontsize=10)
    return finish_figure(fig, out, f"moving_{report_name(data)}", footer)


def report_name(data: dict[str, Any]) -> str:
    """The report's file name: the planning mode, ``_devplan`` for the plan monitor's deviation from the plan,
    and a ``static_`` prefix for the static world."""
    deviation = data.get("deviation", "step")
    name = data["planning"] if deviation == "step" else f"{data['planning']}_dev{deviation}"
    return name if _dynamics(data) == "moving" else f"{_dynamics(data)}_{name}"


def setting(data: dict[str, Any]) -> str:
    """The report's setting in words."""
    deviation = ", the monitor's deviation from the plan" if data.get("deviation", "step") != "step" else ""
    return f"{_world(data)}{data['planning']} planning{deviation}"


def _dynamics(data: dict[str, Any]) -> str:
    """The report's world: ``moving`` unless it says otherwise (the moving reports carry no ``dynamics``)."""
    return str(data.get("dynamics", "moving"))


def _world(data: dict[str, Any]) -> str:
    """``static world, `` for a report of the static world, nothing for the moving one."""
    return "" if _dynamics(data) == "moving" else f"{_dynamics(data)} world, "


def moving_outputs(report: Report) -> list[Path]:
    """``moving/<planning>.json``, ``moving/<planning>.md`` and the figure."""
    data = moving_results(report)
    name = report_name(data)
    counts = (
        "; ".join(
            f"{env}: {max((len(r['seeds']) for r in rows.values()), default=0)} seeds"
            for env, rows in data["envs"].items()
            if rows
        )
        or "no finished run"
    )
    footer = report.footer(counts)
    folder = report.out / "moving"
    write_json(folder / f"{name}.json", data)
    world = "Moving worlds, " if _dynamics(data) == "moving" else "The "
    heading = f"# {world}{setting(data)}: whole plans against interruptible ones\n\n"
    write_text(folder / f"{name}.md", heading + moving_table(data) + "\n\n" + footer + "\n")
    made = [folder / f"{name}.json", folder / f"{name}.md"]
    if any(data["envs"].values()):
        made.append(moving_figure(data, report.out, footer))
    return made

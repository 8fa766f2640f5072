"""The experiments' figures (matplotlib, Agg): option shares against a swept value, joint-training
curves, worsening's before/after shares, and one rendered image per env. Each carries its
provenance (seeds, episodes, machine, command) in a caption and is written atomically."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

from training.stats import OPTIONS, title
from wtp_meta.atomic import write_with
from wtp_sim import env_names

COLOURS = {"reactive": "#1b9e77", "short": "#d95f02", "medium": "#7570b3", "long": "#e7298a"}


def _figure_path(out: Path, name: str) -> Path:
    return out / "figures" / f"{name}.png"


def _caption(fig: Any, text: str) -> None:
    """The figure's provenance (seeds, episodes, machine, command) under the panels."""
    import textwrap

    width = max(60, int(fig.get_figwidth() * 16))
    fig.text(0.01, 0.0, textwrap.fill(text, width), fontsize=7, va="top", ha="left")


def finish_figure(fig: Any, out: Path, name: str, footer: str | None = None) -> Path:
    """Lay the figure out, caption it with its provenance, write ``figures/<name>.png`` and close it."""
    import matplotlib.pyplot as plt

    fig.tight_layout()
    if footer is not None:
        _caption(fig, footer)
    path = _figure_path(out, name)
    _save(fig, path)
    plt.close(fig)
    return path


def _save(fig: Any, path: Path) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    write_with(path, lambda tmp: fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight"))


def sweep_figure(data: dict[str, Any], out: Path, footer: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = [e for e, v in data["envs"].items() if v]
    panels = [("average", "Average over envs", data["average"])] + [(e, title(e), data["envs"][e]) for e in envs]
    fig, axes = plt.subplots(2, len(panels), figsize=(3.2 * len(panels), 6.0), squeeze=False)
    values = [str(v) for v in data["values"]]
    for column, (_, name, by_value) in enumerate(panels):
        ax = axes[0][column]
        xs = [i for i, v in enumerate(values) if v in by_value]
        for option in OPTIONS:
            ys = [by_value[values[i]]["option_pct"][option] for i in xs]
            lo = [by_value[values[i]]["option_pct_ci95"][option][0] for i in xs]
            hi = [by_value[values[i]]["option_pct_ci95"][option][1] for i in xs]
            ax.plot(xs, ys, "o-", color=COLOURS[option], label=option)
            ax.fill_between(xs, lo, hi, color=COLOURS[option], alpha=0.2)
        ax.set_xticks(range(len(values)), values)
        ax.set_ylim(-2, 102)
        ax.set_title(name, fontsize=10)
        ax.set_xlabel(data["parameter"])
        if column == 0:
            ax.set_ylabel("meta-actions (%)")
            ax.legend(fontsize=7)
        ax = axes[1][column]
        if column == 0:
            ax.axis("off")  # a return averaged over envs would mix scales
            continue
        ys = [by_value[values[i]]["mean_return"] for i in xs]
        lo = [by_value[values[i]]["ci95"][0] for i in xs]
        hi = [by_value[values[i]]["ci95"][1] for i in xs]
        ax.plot(xs, ys, "o-", color="black", label="meta-policy")
        ax.fill_between(xs, lo, hi, color="black", alpha=0.15)
        oracle = [i for i in xs if "oracle_return" in by_value[values[i]]]
        if oracle:
            ax.plot(oracle, [by_value[values[i]]["oracle_return"] for i in oracle], "s--", color="grey", label="oracle")
        ax.plot(xs, [by_value[values[i]]["best_fixed_return"] for i in xs], "x:", color="tab:blue", label="best fixed")
        ax.set_xticks(range(len(values)), values)
        ax.set_xlabel(data["parameter"])
        if column == 1:
            ax.set_ylabel("episode return")
            ax.legend(fontsize=7)
    return finish_figure(fig, out, f"sweep_{data['parameter']}", footer)


def joint_figure(curves: list[dict[str, Any]], out: Path, footer: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = (("mean_return", "return"), ("reactive_pct", "reactive (%)"), ("mean_uncertainty", "mean uncertainty"))
    fig, axes = plt.subplots(len(keys), len(curves), figsize=(3.6 * len(curves), 7.5), squeeze=False)
    for column, data in enumerate(curves):
        for row, (key, label) in enumerate(keys):
            ax = axes[row][column]
            points = [
                (s, m, lo, hi)
                for s, m, lo, hi in zip(
                    data["steps"], data[key]["mean"], data[key]["ci95_low"], data[key]["ci95_high"], strict=True
                )
                if m is not None
            ]
            if points:
                steps, means, lows, highs = (list(v) for v in zip(*points, strict=True))
                ax.plot(steps, means, color="black")
                ax.fill_between(steps, lows, highs, color="black", alpha=0.15)
            if row == 0:
                ax.set_title(f"{title(data['env'])} ({data['seeds']} seeds)", fontsize=10)
            if column == 0:
                ax.set_ylabel(label)
            if row == len(keys) - 1:
                ax.set_xlabel("PPO meta-steps")
    return finish_figure(fig, out, "joint_training", footer)


def worsening_figure(results: list[dict[str, Any]], out: Path, footer: str) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(results), figsize=(3.8 * len(results), 3.4), squeeze=False)
    for column, data in enumerate(results):
        ax = axes[0][column]
        levels = list(data["levels"])
        for offset, (key, style) in enumerate((("meta_before", "o--"), ("meta", "s-"))):
            xs = [i for i, v in enumerate(levels) if key in data["levels"][v]]
            ys = [data["levels"][levels[i]][key]["option_pct"]["reactive"] for i in xs]
            label = "converged policy, degraded ensemble" if key == "meta_before" else "after fine-tuning"
            ax.plot([x + 0.05 * offset for x in xs], ys, style, label=label)
        ax.set_xticks(range(len(levels)), levels)
        ax.set_xlabel("weight-noise level (x weight std)")
        ax.set_ylabel("reactive meta-actions (%)")
        ax.set_ylim(-2, 102)
        ax.set_title(title(data["env"]), fontsize=10)
        if column == 0:
            ax.legend(fontsize=7)
    return finish_figure(fig, out, "worsening", footer)


def environments_figure(out: Path, envs: Sequence[str] | None = None) -> Path:
    """One rendered image per env (its first task's start), side by side."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from wtp_sim import make_env

    names = list(envs or env_names())
    fig, axes = plt.subplots(1, len(names), figsize=(3.0 * len(names), 3.2), squeeze=False)
    for ax, name in zip(axes[0], names, strict=True):
        env = make_env(name, render_mode="rgb_array")
        env.reset(seed=0, options={"task": 0})
        ax.imshow(env.render())
        ax.set_title(title(name), fontsize=11)
        ax.axis("off")
        env.close()
    return finish_figure(fig, out, "environments")


TABLE1_METHODS = ("reactive", "short", "medium", "long", "meta", "oracle")
"""Table 1's rows in its figure, bottom to top as read: the fixed options, the meta-policy, the optimum."""


def table1_figure(summaries: Sequence[dict[str, Any]], out: Path) -> Path:
    """Table 1 as a figure: per env, each method's episode cost (minus the mean return) with its 95% CI,
    on a log scale so that always-reactive's long episodes and the planners' short ones share an axis."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import NullFormatter, ScalarFormatter

    fig, axes = plt.subplots(1, len(summaries), figsize=(3.0 * len(summaries), 2.8), squeeze=False)
    colours = {**COLOURS, "meta": "#000000", "oracle": "#999999"}
    for ax, summary in zip(axes[0], summaries, strict=True):
        methods = [m for m in TABLE1_METHODS if m in summary["methods"]]
        costs = [-summary["methods"][m]["mean"] for m in methods]
        lows = [cost - -summary["methods"][m]["ci95"][1] for m, cost in zip(methods, costs, strict=True)]
        highs = [-summary["methods"][m]["ci95"][0] - cost for m, cost in zip(methods, costs, strict=True)]
        ax.barh(range(len(methods)), costs, xerr=[lows, highs], color=[colours[m] for m in methods], capsize=2)
        ax.set_yticks(range(len(methods)), methods)
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        low, high = min(costs) / 1.5, max(costs) * 1.5
        ax.set_xlim(low, high)
        ax.set_xticks([t for t in (3, 10, 30, 100, 300, 1000) if low <= t <= high])
        ax.xaxis.set_major_formatter(ScalarFormatter())
        ax.set_xlabel("episode cost (-return), log")
        seeds = len(summary["seeds"])
        ax.set_title(f"{title(summary['env'])} ({seeds} seeds)", fontsize=10)
    footer = (
        "Table 1 (results/table1.md): mean over seeds of each seed's mean over "
        f"{summaries[0]['episodes_per_seed']} evaluation episodes, 95% bootstrap CI; lower is better. "
        f"Machine: {', '.join(sorted({s['machine'] for s in summaries}))}. Command: python -m training reproduce"
    )
    return finish_figure(fig, out, "table1", footer)

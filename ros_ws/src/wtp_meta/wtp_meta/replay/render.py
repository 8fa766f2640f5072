"""Drawing a recorded episode: its trajectory over the env's start frame (matplotlib, headless).

The env draws (``TaskEnv.draw``): it gives the start frame of the task variant and the agent's
pixel position for every recorded world state. Each world step becomes a line segment coloured by
the option that took it (reactive orange, short / medium / long light to dark blue); the start is
a hollow square, the end a filled one.
"""

from __future__ import annotations

import io
from pathlib import Path
from typing import Any

import numpy as np

from wtp_meta.atomic import atomic_path

OPTION_COLOURS = ("#eb8214", "#78aae6", "#2864d2", "#14288c")
"""Path colour per option: reactive, short, medium, long."""


def trajectory(
    world_states: list[Any], decisions: list[Any], dynamics: str = "static"
) -> tuple[np.ndarray, np.ndarray, list[int]]:
    """``(frame, points, step_options)`` of a recorded episode (messages of ``rosbags``; ``dynamics``: the
    bag's world, whose state vectors carry the movers when it is ``moving``)."""
    from wtp_sim import EnvConfig, make_env

    states = {int(ws.step): ws for ws in world_states}  # one per step (the last one wins)
    env = make_env(world_states[0].env, EnvConfig(dynamics=dynamics))
    decoded = [env.decode_state_vector(states[step].state) for step in sorted(states)]
    task, variant, _ = decoded[0]
    frame, points = env.draw(task, variant, [state for _, _, state in decoded])
    step_options = [int(d.option) for d in decisions for _ in range(int(d.steps_executed))]
    return frame, points, step_options


def render_png(world_states: list[Any], decisions: list[Any], title: str = "", dynamics: str = "static") -> bytes:
    """The episode's trajectory over its start frame, as PNG bytes (the agent's path; movers are not drawn)."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib import pyplot as plt

    frame, points, step_options = trajectory(world_states, decisions, dynamics)
    height, width = frame.shape[:2]
    figure = plt.figure(figsize=(width / 50, height / 50), dpi=100)
    axes = figure.add_axes((0, 0, 1, 1))
    axes.imshow(frame, interpolation="nearest")
    for i in range(1, len(points)):
        option = step_options[i - 1] if i - 1 < len(step_options) else 0
        axes.plot(points[i - 1 : i + 1, 0], points[i - 1 : i + 1, 1], color=OPTION_COLOURS[option], linewidth=2)
    axes.plot(*points[0], marker="s", markersize=9, markerfacecolor="none", markeredgecolor="black")
    axes.plot(*points[-1], marker="s", markersize=5, color="black")
    if title:
        axes.text(2, 2, title, fontsize=7, va="top", color="black", backgroundcolor="white")
    axes.set_xlim(-0.5, width - 0.5)
    axes.set_ylim(height - 0.5, -0.5)
    axes.axis("off")
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    plt.close(figure)
    return buffer.getvalue()


def write_png(path: Path, data: bytes) -> None:
    """Write PNG bytes atomically."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)

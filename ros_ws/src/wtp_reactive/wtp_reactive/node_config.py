"""Parameters of ``reactive_node`` (ROS-free, so bringup and tests build them without ROS)."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class ReactiveNodeConfig:
    """Parameters of the reactive-policy node."""

    env: str = "maze"
    """Environment whose observations arrive (its camera names choose the image topics)."""
    ensemble: str = ""
    """Path of the ensemble file (wtp_reactive.save_ensemble); required."""
    torch_threads: int = 1
    """Torch threads of this process (one small forward pass per decision is fastest single-threaded)."""

    def __post_init__(self) -> None:
        if not (isinstance(self.torch_threads, int) and self.torch_threads >= 1):
            raise ValueError(f"torch_threads must be an integer >= 1, got {self.torch_threads!r}")

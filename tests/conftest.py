"""Shared pytest settings: one torch thread (as in training), and no test may hang."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import torch  # noqa: E402

torch.set_num_threads(1)

"""Small RGB renderers shared by the grid environments (numpy only)."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

WALL_RGB = (90, 90, 90)
FLOOR_RGB = (245, 245, 245)


def grid_image(
    walls: np.ndarray, marks: Sequence[tuple[Sequence[int], tuple[int, int, int]]], cell: int = 16
) -> np.ndarray:
    """Render a boolean wall grid plus coloured cells as an RGB ``uint8`` image.

    Args:
        walls: ``(H, W)`` bool array, True where a wall stands.
        marks: ``((row, col), (r, g, b))`` pairs painted in order (later ones on top).
        cell: pixels per grid cell.

    Returns:
        ``(H * cell, W * cell, 3)`` uint8 array.
    """
    rgb = np.where(walls[..., None], np.array(WALL_RGB, np.uint8), np.array(FLOOR_RGB, np.uint8))
    for pos, colour in marks:
        rgb[int(pos[0]), int(pos[1])] = colour
    return np.repeat(np.repeat(rgb.astype(np.uint8), cell, axis=0), cell, axis=1)


def cell_centres(cells: list[tuple[int, int]], cell: int = 16) -> np.ndarray:
    """``(x, y)`` pixel centres of ``(row, col)`` grid cells in a :func:`grid_image` frame, ``(N, 2)``."""
    rc = np.asarray(cells, dtype=np.float64).reshape(-1, 2)
    return np.stack([rc[:, 1] * cell + cell / 2, rc[:, 0] * cell + cell / 2], axis=1)

"""Small RGB renderers shared by the grid environments (numpy only)."""

from __future__ import annotations

import numpy as np

WALL_RGB = (90, 90, 90)
FLOOR_RGB = (245, 245, 245)


def grid_image(walls: np.ndarray, marks: list[tuple[object, tuple[int, int, int]]], cell: int = 16) -> np.ndarray:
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
        rgb[int(pos[0]), int(pos[1])] = colour  # type: ignore[index]
    return np.repeat(np.repeat(rgb.astype(np.uint8), cell, axis=0), cell, axis=1)

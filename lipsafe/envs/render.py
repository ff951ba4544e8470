"""Top views of the planar tasks: discs on a light background over the square ``[-1, 1]²``."""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

HAZARD = (230, 90, 80)
GOAL = (90, 180, 90)
AGENT = (30, 60, 200)


def pixel_centres(size: int) -> np.ndarray:
    """Coordinates in ``[-1, 1]`` of the centres of ``size`` pixels along an axis (x rightward; rows go
    down, so a row's y is the negative)."""
    return (np.arange(size) + 0.5) / size * 2.0 - 1.0


def top_view(discs: Iterable[tuple[np.ndarray, float, tuple[int, int, int]]], size: int = 256) -> np.ndarray:
    """A ``(size, size, 3)`` uint8 image with each ``(centre, radius, colour)`` disc drawn in order."""
    coords = pixel_centres(size)
    x, y = np.meshgrid(coords, -coords)  # image rows go down, y goes up
    image = np.full((size, size, 3), 245, dtype=np.uint8)
    for centre, radius, colour in discs:
        image[(x - centre[0]) ** 2 + (y - centre[1]) ** 2 <= radius**2] = colour
    return image

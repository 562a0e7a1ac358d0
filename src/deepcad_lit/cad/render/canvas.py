"""What every picture is drawn on and with: the background and part colours, the size
check, supersampling and its box filter down, and the disc brush of lines and dots."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Union

import numpy as np

# The part colour (RGB 0-255) and the background.
PART_COLOR = (150, 184, 222)
BACKGROUND = (255, 255, 255)
# Anti-aliasing: the image is drawn this many times larger, then box-filtered down.
SUPERSAMPLE = 2

Color = Union[Sequence[int], None]


def _disc(radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Integer pixel offsets (dy, dx) of a disc of ``radius`` pixels (at least the centre)."""
    r = max(int(math.ceil(radius)), 0)
    dy, dx = np.mgrid[-r:r + 1, -r:r + 1]
    m = dy ** 2 + dx ** 2 <= max(radius, 0.5) ** 2
    return dy[m], dx[m]


def _finish(rgb: np.ndarray, size: int, ss: int) -> np.ndarray:
    """Box-filter a (size*ss, size*ss, 3) float picture down to (size, size, 3) uint8."""
    if ss > 1:
        rgb = rgb.reshape(size, ss, size, ss, 3).mean(axis=(1, 3))
    return np.clip(np.rint(rgb), 0, 255).astype(np.uint8)


def _check_size(size: int) -> int:
    size = int(size)
    if size < 8:
        raise ValueError(f"size={size}: a picture needs at least 8 pixels")
    return size

"""PNG files of pictures, written atomically, with the picture's :class:`Framing` stored in
the PNG's text (so that pictures drawn apart can later be shown at one scale)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from PIL import Image

from ..atomic import atomic_path
from .camera import Framing
from .text import _as_rgb

# The PNG text key under which save_png stores a picture's Framing.
FRAME_KEY = "deepcad_lit.framing"


def save_png(image: np.ndarray, path: str | os.PathLike, frame: Framing | None = None) -> Path:
    """Write an (H, W, 3) uint8 picture as a PNG at ``path``, atomically; returns the path.
    ``frame``: the picture's :class:`Framing`, stored in the PNG (:func:`load_png`)."""
    from PIL.PngImagePlugin import PngInfo

    path = Path(path)
    img = Image.fromarray(_as_rgb(image, 256), "RGB")
    info = None
    if frame is not None:
        info = PngInfo()
        info.add_text(FRAME_KEY, frame.to_json())
    with atomic_path(path) as tmp:
        img.save(tmp, format="PNG", pnginfo=info)
    return path


def load_png(path: str | os.PathLike) -> tuple[np.ndarray, Framing | None]:
    """(the (H, W, 3) uint8 picture of a PNG file, the :class:`Framing` :func:`save_png`
    stored in it or None)."""
    with Image.open(path) as im:
        text = getattr(im, "text", {}) or {}
        frame = Framing.from_json(text[FRAME_KEY]) if FRAME_KEY in text else None
        return np.asarray(im.convert("RGB")), frame

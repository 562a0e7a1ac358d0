"""Text on pictures: fonts, wrapping, placeholder tiles (a failure reason on grey), caption
strips, and any gallery item (an image array, a reason, None) made an RGB tile."""

from __future__ import annotations

from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from .canvas import BACKGROUND, _check_size

# Captions: at most this many lines under a tile, then "..."; under a pair of tiles (ground
# truth beside reconstruction: an id, a failure reason, now and then a scale note), more.
CAPTION_LINES = 2
PAIR_CAPTION_LINES = 4
PLACEHOLDER_COLOR = (232, 232, 232)
TEXT_COLOR = (40, 40, 40)


def _font(px: int):
    try:
        return ImageFont.load_default(size=px)
    except TypeError:                       # Pillow < 10.1: the fixed bitmap font
        return ImageFont.load_default()


def _font_px(width: int) -> int:
    return int(min(max(round(width / 19), 10), 18))


def _text_width(font, text: str) -> float:
    return float(font.getlength(text))


def _wrap(text: str, font, width: float, max_lines: int | None) -> list[str]:
    """``text`` broken into lines no wider than ``width`` pixels (words first, then within
    long words such as paths); past ``max_lines`` the last line ends in an ellipsis, after
    its last whole word that leaves room for it (a line of one word: after its letters that
    do)."""
    lines: list[str] = []
    for para in str(text).splitlines() or [""]:
        cur = ""
        for word in para.split(" "):
            cand = word if not cur else cur + " " + word
            if _text_width(font, cand) <= width:
                cur = cand
                continue
            if cur:
                lines.append(cur)
            cur = ""
            while _text_width(font, word) > width and len(word) > 1:
                k = len(word)
                while k > 1 and _text_width(font, word[:k]) > width:
                    k -= 1
                lines.append(word[:k])
                word = word[k:]
            cur = word
        lines.append(cur)
    if max_lines is not None and len(lines) > max_lines:
        last = lines[max_lines - 1]
        while last and _text_width(font, last + "\u2026") > width:
            last = last.rsplit(" ", 1)[0] if " " in last.strip() else last[:-1]
        lines = lines[:max_lines - 1] + [last + "\u2026"]
    return lines


def _line_height(font) -> int:
    box = font.getbbox("Ag")
    return int(box[3] - box[1]) + 4


def _as_rgb(image: Any, size: int) -> np.ndarray:
    """An (H, W, 3) uint8 picture from an image array ((H, W), (H, W, 3|4)), or a placeholder
    for a string (a failure reason) or None."""
    if image is None:
        return placeholder("no picture", size)
    if isinstance(image, str):
        return placeholder(image, size)
    a = np.asarray(image)
    if a.dtype != np.uint8:
        a = np.clip(np.rint(a), 0, 255).astype(np.uint8)
    if a.ndim == 2:
        a = np.repeat(a[..., None], 3, axis=2)
    if a.ndim != 3 or a.shape[2] not in (3, 4):
        raise ValueError(f"an image of shape {a.shape}: expected (H, W) or (H, W, 3|4)")
    return np.ascontiguousarray(a[..., :3])


def placeholder(text: str, size: int = 256) -> np.ndarray:
    """A light-grey (size, size, 3) uint8 tile with ``text`` wrapped in it (the tile of a model
    that has no picture: its failure reason)."""
    size = _check_size(size)
    img = Image.new("RGB", (size, size), PLACEHOLDER_COLOR)
    draw = ImageDraw.Draw(img)
    font = _font(_font_px(size))
    pad = max(size // 16, 4)
    lh = _line_height(font)
    lines = _wrap(text, font, size - 2 * pad, max(1, (size - 2 * pad) // lh))
    y = (size - lh * len(lines)) // 2
    for line in lines:
        x = (size - _text_width(font, line)) / 2
        draw.text((x, y), line, fill=TEXT_COLOR, font=font)
        y += lh
    draw.rectangle([0, 0, size - 1, size - 1], outline=(200, 200, 200))
    return np.asarray(img)


def _text_strip(text: str, width: int, font_px: int | None = None,
                max_lines: int | None = CAPTION_LINES, bold: bool = False) -> np.ndarray:
    font = _font(font_px or _font_px(width))
    lh = _line_height(font)
    lines = _wrap(text, font, width - 4, max_lines)
    img = Image.new("RGB", (width, lh * len(lines) + 4), BACKGROUND)
    draw = ImageDraw.Draw(img)
    for i, line in enumerate(lines):
        x = max((width - _text_width(font, line)) / 2, 2)
        draw.text((x, 2 + i * lh), line, fill=TEXT_COLOR, font=font,
                  stroke_width=1 if bold else 0, stroke_fill=TEXT_COLOR)
    return np.asarray(img)


def caption(image: np.ndarray, text: str, max_lines: int = CAPTION_LINES) -> np.ndarray:
    """``image`` (H, W, 3) with ``text`` under it, centred, wrapped to its width and cut to
    ``max_lines`` lines (:data:`CAPTION_LINES`): (H + strip, W, 3) uint8."""
    img = _as_rgb(image, 256)
    font_px = _font_px(min(img.shape[0], img.shape[1]))      # a pair's caption: a tile's font
    return np.concatenate([img, _text_strip(text, img.shape[1], font_px, max_lines)], axis=0)

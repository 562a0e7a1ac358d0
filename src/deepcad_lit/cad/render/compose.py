"""Pictures composed: gallery grids, pair galleries (ground truth beside reconstruction),
and pictures drawn each on its own framing shown at one scale."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np
from PIL import Image

from .camera import Framing
from .canvas import BACKGROUND
from .text import (CAPTION_LINES, PAIR_CAPTION_LINES, _as_rgb, _font_px, _text_strip, caption,
                   placeholder)

# At one scale (at_one_scale), a shape keeps at least this share of the width it has in its
# own picture; a smaller one is drawn at its own scale instead (and its caption says so).
ONE_SCALE_MIN_SHARE = 0.25


def _pad_to(img: np.ndarray, h: int, w: int) -> np.ndarray:
    out = np.empty((h, w, 3), dtype=np.uint8)
    out[:] = BACKGROUND
    out[: img.shape[0], : img.shape[1]] = img
    return out


def _shrink(image: np.ndarray, share: float) -> np.ndarray:
    """``image`` (H, W, 3) uint8 drawn ``share`` (0 < share <= 1) times as large, centred on
    white in a picture of its own size."""
    if share >= 0.999:
        return image
    h, w = image.shape[:2]
    nh, nw = max(int(round(h * share)), 1), max(int(round(w * share)), 1)
    small = np.asarray(Image.fromarray(image, "RGB").resize((nw, nh), Image.LANCZOS))
    out = np.empty_like(image)
    out[:] = BACKGROUND
    y, x = (h - nh) // 2, (w - nw) // 2
    out[y:y + nh, x:x + nw] = small
    return out


def at_one_scale(images: Sequence[Any], frames: Sequence[Framing | None],
                 min_share: float = ONE_SCALE_MIN_SHARE) -> tuple[list[Any], list[float | None]]:
    """Pictures drawn each on its own framing (:func:`render_solid_framed`), shown at one
    scale: that of the largest framing, so every shape still fits its tile.

    ``images``: (S, S, 3) uint8 pictures of one size, or placeholders (a str, None), each
    with its ``frames`` item (None: unknown, left as it is). A picture whose shape would keep
    less than ``min_share`` of its width at that scale is left at its own scale.

    Returns (the pictures, ``zoom``): ``zoom[i]`` is 1.0 for a picture at the one scale, the
    factor by which picture i is drawn larger than that scale where it keeps its own (> 1),
    None where it has no framing.
    """
    items, frames = list(images), list(frames)
    if len(items) != len(frames):
        raise ValueError(f"{len(frames)} framings for {len(items)} images")
    halves = [f.half if f is not None and isinstance(im, np.ndarray) else None
              for im, f in zip(items, frames)]
    known = [h for h in halves if h is not None]
    if not known:
        return items, [None] * len(items)
    ref = max(known)
    out: list[Any] = []
    zoom: list[float | None] = []
    for im, h in zip(items, halves):
        if h is None:
            out.append(im)
            zoom.append(None)
        elif h / ref >= min_share:
            out.append(_shrink(np.asarray(im, dtype=np.uint8), h / ref))
            zoom.append(1.0)
        else:
            out.append(im)
            zoom.append(ref / h)
    return out, zoom


def _times(x: float) -> str:
    return f"{x:.1f}x" if x < 100 else f"{x:.0f}x"


def scale_note(left: Framing | None, right: Framing | None, zoom: Sequence[float | None],
               right_label: str = "reconstruction") -> str | None:
    """The caption line of a pair that :func:`at_one_scale` could not show at one scale
    (``zoom`` of the two), e.g. ``"different scales: reconstruction 8.2x larger"``; None where
    both are at one scale (or either has no picture)."""
    if left is None or right is None or all(z in (None, 1.0) for z in zoom):
        return None
    ratio = right.half / left.half
    word = "larger" if ratio > 1 else "smaller"
    return f"different scales: {right_label} {_times(max(ratio, 1 / ratio))} {word}"


def gallery(images: Sequence[Any], captions: Sequence[str] | None = None,
            cols: int | None = None, title: str | None = None, gap: int = 6,
            frames: Sequence[Framing | None] | None = None,
            caption_lines: int = CAPTION_LINES) -> np.ndarray:
    """A grid of pictures, row by row: (H, W, 3) uint8 on white.

    ``images``: (H, W, 3) arrays (tiles of different sizes are padded to the largest); a str
    item becomes a :func:`placeholder` with that text (a failure reason), None a blank one.
    ``captions``: one text per image, under it (wrapped to the tile's width, cut to
    ``caption_lines`` lines, :data:`CAPTION_LINES`). ``cols``: tiles
    per row (default: about square). ``title``: a line over the grid. ``frames``: each
    picture's :class:`Framing` (or None): the pictures are then shown at one scale
    (:func:`at_one_scale`), and the caption of one too small for it starts with the line
    ``"drawn Nx larger"``; without ``frames`` each tile keeps the scale it was drawn at.
    """
    items = list(images)
    if captions is not None and len(captions) != len(items):
        raise ValueError(f"{len(captions)} captions for {len(items)} images")
    if frames is not None:
        items, zoom = at_one_scale(items, frames)
        notes = [f"drawn {_times(z)} larger" if z not in (None, 1.0) else None for z in zoom]
        if any(notes):
            base = list(captions) if captions is not None else [""] * len(items)
            captions = [f"{n}\n{c}" if n else c for n, c in zip(notes, base)]
    ref = next((np.asarray(i).shape[0] for i in items if i is not None and
                not isinstance(i, str)), 256)
    tiles = [_as_rgb(i, ref) for i in items]
    if captions is not None:
        tiles = [caption(t, c, caption_lines) for t, c in zip(tiles, captions)]
    if not tiles:
        tiles = [placeholder("no pictures", ref)]
    cols = int(cols) if cols else max(1, math.ceil(math.sqrt(len(tiles))))
    cols = min(cols, len(tiles))
    rows = math.ceil(len(tiles) / cols)
    th = max(t.shape[0] for t in tiles)
    tw = max(t.shape[1] for t in tiles)
    H = rows * th + (rows + 1) * gap
    W = cols * tw + (cols + 1) * gap
    out = np.empty((H, W, 3), dtype=np.uint8)
    out[:] = BACKGROUND
    for k, t in enumerate(tiles):
        r, c = divmod(k, cols)
        y, x = gap + r * (th + gap), gap + c * (tw + gap)
        out[y:y + th, x:x + tw] = _pad_to(t, th, tw)
    if title:
        strip = _text_strip(title, W, font_px=_font_px(min(th, tw)) + 4, max_lines=None,
                            bold=True)
        out = np.concatenate([strip, out], axis=0)
    return out


def pair_gallery(left: Sequence[Any], right: Sequence[Any], captions: Sequence[str] | None = None,
                 left_label: str = "ground truth", right_label: str = "reconstruction",
                 cols: int | None = None, title: str | None = None,
                 left_frames: Sequence[Framing | None] | None = None,
                 right_frames: Sequence[Framing | None] | None = None) -> np.ndarray:
    """A grid of pairs, each ``left[i]`` beside ``right[i]`` (e.g. ground truth beside its
    reconstruction) under their two labels, with ``captions[i]`` under the pair, wrapped to
    its width and cut to :data:`PAIR_CAPTION_LINES` lines: (H, W, 3) uint8. Items as in
    :func:`gallery` (a str: a placeholder with the failure reason).
    ``cols``: pairs per row (default: about square).

    ``left_frames`` / ``right_frames``: each picture's :class:`Framing` (or None). Each pair
    is then shown at one scale (:func:`at_one_scale`: the smaller shape shrunk to the larger
    one's scale, so a size error shows); a pair that cannot be (one shape under
    :data:`ONE_SCALE_MIN_SHARE` of the other's width) keeps each picture's own scale, and its
    caption starts with :func:`scale_note`'s line (``"different scales: ..."``).
    """
    left, right = list(left), list(right)
    if len(left) != len(right):
        raise ValueError(f"{len(left)} left pictures for {len(right)} right ones")
    if left_frames is not None or right_frames is not None:
        lf = list(left_frames) if left_frames is not None else [None] * len(left)
        rf = list(right_frames) if right_frames is not None else [None] * len(right)
        if len(lf) != len(left) or len(rf) != len(right):
            raise ValueError(f"{len(lf)} + {len(rf)} framings for {len(left)} pairs")
        base = list(captions) if captions is not None else [""] * len(left)
        notes = []
        for i in range(len(left)):
            (left[i], right[i]), zoom = at_one_scale([left[i], right[i]], [lf[i], rf[i]])
            notes.append(scale_note(lf[i], rf[i], zoom, right_label))
        if any(notes):
            captions = [f"{n}\n{c}" if n else c for n, c in zip(notes, base)]
    ref = next((np.asarray(i).shape[0] for i in left + right if i is not None and
                not isinstance(i, str)), 256)
    pairs = []
    for a, b in zip(left, right):
        a, b = _as_rgb(a, ref), _as_rgb(b, ref)
        h, w = max(a.shape[0], b.shape[0]), max(a.shape[1], b.shape[1])
        la, lb = _text_strip(left_label, w, max_lines=1), _text_strip(right_label, w, max_lines=1)
        hh = max(la.shape[0], lb.shape[0])
        head = np.concatenate([_pad_to(la, hh, w), _pad_to(lb, hh, w)], axis=1)
        body = np.concatenate([_pad_to(a, h, w), _pad_to(b, h, w)], axis=1)
        pairs.append(np.concatenate([head, body], axis=0))
    if cols is None and pairs:
        cols = max(1, math.ceil(math.sqrt(len(pairs) / 2)))
    return gallery(pairs, captions, cols=cols, title=title, gap=10,
                   caption_lines=PAIR_CAPTION_LINES)

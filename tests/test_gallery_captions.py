"""A gallery caption longer than its picture is wrapped within the picture's width (shortened
at a whole word past its lines), and the main job's report.md keeps every word of each
gallery model's failure reason."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np

from deepcad_lit.cad import render as R
from deepcad_lit.cad.render.text import PAIR_CAPTION_LINES, _font, _font_px, _text_width, _wrap
from deepcad_lit.cad.workers import CloudResult

# the decoder's reason for a model whose segment starts with a curve (cad/sequence.py)
REASON = "row 15: a segment that does not start with SOL: Line, its rows 15..22"
TILE, GAP = 128, 10


def _ink(a: np.ndarray) -> np.ndarray:
    return a.astype(int).sum(axis=2) < 3 * 128


def test_a_long_pair_caption_wraps_within_the_pair():
    text = f"0000/00000181: {REASON}"
    img = np.full((TILE, TILE, 3), 200, np.uint8)
    g = R.pair_gallery([img], [img], [text])
    pair_w = 2 * TILE
    assert g.shape[1] == pair_w + 2 * GAP
    head = R.pair_gallery([img], [img], None).shape[0]     # the same pair, no caption
    strip = g[head - GAP:]                          # the caption, below the pair's pictures
    ink = _ink(strip)
    assert ink.any()
    cols = np.flatnonzero(ink.any(axis=0))
    assert cols.min() >= GAP and cols.max() < GAP + pair_w     # nothing in the margins
    rows = np.flatnonzero(ink.any(axis=1))
    lines = 1 + int(np.count_nonzero(np.diff(rows) > 1))
    assert lines >= 2                                # it did not fit one line: wrapped

    font = _font(_font_px(min(head - 2 * GAP, pair_w)))     # a pair's caption: a tile's font
    wrapped = _wrap(text, font, pair_w - 4, PAIR_CAPTION_LINES)
    assert 2 <= len(wrapped) <= PAIR_CAPTION_LINES
    assert all(_text_width(font, line) <= pair_w - 4 for line in wrapped)
    assert " ".join(wrapped) == text                 # every word, in order, none cut


def test_a_caption_past_its_lines_is_shortened_at_a_whole_word():
    font = _font(14)
    text = " ".join([REASON] * 6)
    for width in range(120, 330, 3):       # last lines too full for the ellipsis among them
        lines = _wrap(text, font, width, 2)
        assert len(lines) == 2 and lines[-1].endswith("\u2026")
        assert all(_text_width(font, line) <= width for line in lines)
        shown = " ".join(lines)[:-1]
        assert text.startswith(shown) and text[len(shown)] == " "      # at a word's end


def test_the_main_job_captions_and_reports_the_whole_reason(tmp_path, monkeypatch):
    from omegaconf import open_dict
    from test_train_cli import compose_run

    from deepcad_lit.tasks import main

    long_reason = REASON + "; and a second clause of the reason that a tile has no room for"
    chosen = [SimpleNamespace(id="0000/00000181"), SimpleNamespace(id="0000/00000182")]
    paths = {(k, p.id): str(tmp_path / f"{p.id[5:]}_{k}.h5") for p in chosen
             for k in ("gt", "rec")}
    ok = CloudResult(np.zeros((4, 3), np.float32))
    results = {("gt", "0000/00000181"): ok, ("gt", "0000/00000182"): ok,
               ("rec", "0000/00000181"): CloudResult(None, long_reason),
               ("rec", "0000/00000182"): ok}
    calls, real = [], R.pair_gallery
    monkeypatch.setattr(R, "pair_gallery", lambda *a, **kw: calls.append(a) or real(*a, **kw))
    assert main._pair_gallery(tmp_path / "gallery.png", chosen, paths, results).is_file()
    (args,) = calls
    assert args[2] == [f"0000/00000181: {long_reason}", "0000/00000182: valid"]

    reasons = main.gallery_reasons(chosen, results)
    assert reasons == {"0000/00000181": long_reason}
    summary = {"models": 100, "acc_cmd": 0.9, "acc_param": 0.6, "cd_median_x1e3": 1.0,
               "invalid_ratio": 0.01, "invalid_by_reason": {"a segment": 1}}
    result = {"autoencoder": {"global_step": 1, "metrics": {}, "best_checkpoint": "ae.ckpt"},
              "reconstruction": {"summary": summary, "strict": None, "eval_dir": "e",
                                 "gallery": "g.png", "reconstructions": "r", "step_files": 1,
                                 "gallery_invalid": reasons},
              "machine": main.machine(), "data": "d", "finished": "now", "seconds": 60.0,
              "stage_seconds": {"autoencoder": 1.0}, "curves": {}}
    cfg = compose_run([], tmp_path / "run")
    with open_dict(cfg):
        del cfg["hydra"]
    md = main.write_markdown(tmp_path, cfg, result).read_text().splitlines()
    assert f"- `0000/00000181`: {long_reason}" in md
    assert not any("00000182`:" in line for line in md)

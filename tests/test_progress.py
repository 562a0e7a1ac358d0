"""The one progress bar: its look (label, done/total, counters, times), its updates, and
nothing at all when it is off or transient."""

from __future__ import annotations

import re

import pytest

from deepcad_lit.progress import progress_bar


def test_the_bar_shows_its_label_count_and_counters(capsys):
    with progress_bar("convert", 3, counters={"invalid": 0}) as update:
        for i in range(3):
            update(advance=1, invalid=i)
    out = capsys.readouterr().out
    # what a captured console keeps: the last frame, the step's name first
    assert re.search(r"convert .* 3/3 invalid 2 \d:\d\d:\d\d", out), out


def test_updates_set_the_count_and_the_total(capsys):
    with progress_bar("procedural models", None) as update:      # the total comes later
        update(completed=2, total=5)
    assert "procedural models" in (out := capsys.readouterr().out) and "2/5" in out, out
    with progress_bar("clouds", 10, completed=4) as update:        # a resume starts at 4
        update(advance=3)
    assert "7/10" in capsys.readouterr().out


def test_off_or_transient_draws_nothing(capsys):
    with progress_bar("reconstruct", 3, enabled=False) as update:
        update(advance=1, invalid=2)                 # any update is accepted and ignored
    assert capsys.readouterr().out == ""
    with progress_bar("encode train", 3, transient=True) as update:
        update(advance=3)
    assert capsys.readouterr().out.strip() == ""     # cleared (a captured console: a newline)


def test_the_bar_stops_when_the_block_fails(capsys):
    with pytest.raises(ValueError, match="a worker"):
        with progress_bar("solids", 4) as update:
            update(advance=1)
            raise ValueError("a worker failed")
    assert "1/4" in capsys.readouterr().out          # drawn once more, then stopped

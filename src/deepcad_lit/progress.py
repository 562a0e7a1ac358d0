"""The progress bar of every long step: one look, drawn by Rich -- the step's name in bold, the
bar, done/total, any counters the step keeps (``invalid 3``), the time taken and the time left.

Standard library only at import (``cad/`` uses it too); Rich is imported when a bar is drawn.
"""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator
from typing import Any


def _ignore(**_: Any) -> None:
    pass


@contextlib.contextmanager
def progress_bar(label: str, total: float | None, *, enabled: bool = True, completed: float = 0,
                 counters: dict[str, Any] | None = None, transient: bool = False
                 ) -> Iterator[Callable[..., None]]:
    """A bar of ``total`` steps (None: unknown yet) shown while the block runs.

    Yields ``update(**kw)``, Rich's ``Progress.update`` of the bar's task: ``advance=n``,
    ``completed=n``, ``total=n``, or a counter's new value (``invalid=3``; ``counters`` names
    them with their first values). ``enabled=False``: nothing is drawn and ``update`` does
    nothing. ``transient``: the bar is cleared when the block ends.
    """
    if not enabled:
        yield _ignore
        return
    from rich.progress import (BarColumn, MofNCompleteColumn, Progress, TextColumn,
                               TimeElapsedColumn, TimeRemainingColumn)
    counters = dict(counters or {})
    bar = Progress(TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(),
                   *(TextColumn(f"{name} {{task.fields[{name}]}}") for name in counters),
                   TimeElapsedColumn(), TimeRemainingColumn(), transient=transient)
    task = bar.add_task(label, total=total, completed=completed, **counters)
    bar.start()
    try:
        yield lambda **kw: bar.update(task, **kw)
    finally:
        bar.stop()

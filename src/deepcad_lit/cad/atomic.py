"""Atomic file writes: the one way every job of the project writes a file.

A writer fills a temporary file beside the target, which then replaces the target in one
``os.replace``; a killed writer leaves at most a ``.tmp-*`` file (which resuming jobs delete),
never a half-written target.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator

TMP_PREFIX = ".tmp-"


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, prefix: str = TMP_PREFIX) -> Iterator[str]:
    """Yield a temporary path beside ``path``; on leaving, it becomes ``path``.

    If the block raises, the temporary file is removed and ``path`` is left as it was.

    >>> import pathlib, tempfile as t
    >>> target = pathlib.Path(t.mkdtemp()) / "out.txt"
    >>> with atomic_path(target) as tmp:
    ...     _ = pathlib.Path(tmp).write_text("done")
    >>> target.read_text()
    'done'
    """
    path = os.fspath(path)
    folder = os.path.dirname(path) or "."
    os.makedirs(folder, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=folder, prefix=prefix, suffix=os.path.splitext(path)[1])
    os.close(fd)
    try:
        yield tmp
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise


def write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding="utf-8") as f:
        f.write(text)

"""What a job that failed leaves in its run folder: ``failed.json``, the error and its message.

The CLI (``deepcad_lit.__main__``) writes it when a job raises, and removes an earlier one
when a new attempt starts in the same folder; ``task=collect`` reads it, so a failed run of a
multirun is a row marked failed (with why) rather than a row that is missing. Standard
library only: every job imports this before its own imports.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any

FAILED_NAME = "failed.json"


def clear_failure(run_dir: str | os.PathLike) -> None:
    """Remove ``run_dir/failed.json`` (a new attempt in the folder: its verdict counts)."""
    (Path(run_dir) / FAILED_NAME).unlink(missing_ok=True)


def write_failure(run_dir: str | os.PathLike, exc: BaseException, task: str | None = None,
                  method: str | None = None) -> Path:
    """``run_dir/failed.json``, atomically: the task, the method, the error's type and its
    message on one line (of the error's cause where Hydra's instantiation wrapped it), the
    time. Returns its path.

    >>> import tempfile
    >>> path = write_failure(tempfile.mkdtemp(), ValueError("no\\nhead"), "train", "Alt-Regr")
    >>> read_failure(path.parent)
    'ValueError: no head'
    """
    from deepcad_lit.cad.atomic import write_text
    # Hydra's InstantiationException says which _target_ raised; the cause says why
    while type(exc).__name__ == "InstantiationException" and exc.__cause__ is not None:
        exc = exc.__cause__
    path = Path(run_dir) / FAILED_NAME
    write_text(path, json.dumps({
        "task": task, "method": method, "error": type(exc).__name__,
        "message": " ".join(str(exc).split()),
        "finished": time.strftime("%Y-%m-%d %H:%M:%S")}, indent=2))
    return path


def failure_record(run_dir: str | os.PathLike) -> dict[str, Any] | None:
    """The contents of ``run_dir/failed.json``; None where there is none. A file that cannot
    be read is a failure too: ``{"error": "unreadable failed.json", "message": why}``."""
    path = Path(run_dir) / FAILED_NAME
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
        if not isinstance(data, dict):
            raise ValueError("not a JSON object")
    except (OSError, ValueError) as e:
        return {"error": f"unreadable {FAILED_NAME}", "message": str(e)}
    return data


def read_failure(run_dir: str | os.PathLike) -> str | None:
    """A failed run's reason, ``"ERROR: message"``; None where the folder has no failure."""
    data = failure_record(run_dir)
    if data is None:
        return None
    message = str(data.get("message") or "").strip()
    return f"{data.get('error') or 'error'}: {message}" if message else str(
        data.get("error") or "error")

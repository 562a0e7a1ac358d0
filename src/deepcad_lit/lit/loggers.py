"""The CSV log of a run: one ``metrics.csv`` across its stages (fit, then test) and across the
processes that write it.

Lightning's CSV writer keeps the file's header (its column names) in memory and trusts it when
it appends. Under ``ddp_spawn`` (``trainer=ddp_spawn``, ``trainer=ddp_sim``) each stage runs in
processes spawned for it from a pickled copy of the logger: the fit's processes wrote
``val/...`` and ``train/...`` columns and ended, and the test's processes start from the main
process's writer, whose header never saw them. Their first save then rewrites the file with
the test's columns only and fails (``ValueError: dict contains fields not in fieldnames``).

:class:`RunCSVLogger` is Lightning's ``CSVLogger`` with a writer that takes the columns of the
file it appends to (:class:`RunCSVWriter`), so whichever process writes next extends the header
the file has rather than the one it remembers.
"""

from __future__ import annotations

import csv

from lightning.fabric.loggers.logger import rank_zero_experiment
from lightning.pytorch.loggers import CSVLogger
from lightning.pytorch.loggers.csv_logs import ExperimentWriter


class RunCSVWriter(ExperimentWriter):
    """Lightning's CSV writer whose header is the union of the file's columns, the columns it
    wrote itself and those of the rows it holds; the file is rewritten only where that adds a
    column. ``metrics_keys`` ends as the file's header (sorted, as Lightning writes it)."""

    def file_header(self) -> list[str]:
        """The column names of ``metrics.csv`` as it is on disk ([] if absent or empty)."""
        if not self._fs.isfile(self.metrics_file_path):
            return []
        with self._fs.open(self.metrics_file_path, "r", newline="") as file:
            return next(csv.reader(file), [])

    def save(self) -> None:
        if not self.metrics:
            return
        on_disk = self.file_header()
        keys = sorted(set(on_disk).union(self.metrics_keys, *self.metrics))
        if on_disk and keys != on_disk:
            self._rewrite_with_new_header(keys)
        self.metrics_keys = keys
        with self._fs.open(self.metrics_file_path, mode="a" if on_disk else "w",
                           newline="") as file:
            writer = csv.DictWriter(file, fieldnames=keys)
            if not on_disk:
                writer.writeheader()
            writer.writerows(self.metrics)
        self.metrics = []


class RunCSVLogger(CSVLogger):
    """``lightning.pytorch.loggers.CSVLogger`` writing through :class:`RunCSVWriter` (same
    arguments, same files)."""

    @property
    @rank_zero_experiment
    def experiment(self) -> RunCSVWriter:
        """The writer (made on first use, in the process of global rank 0; a dummy on the
        others), as Lightning's own property makes it, of :class:`RunCSVWriter`."""
        if self._experiment is None:
            self._fs.makedirs(self.root_dir, exist_ok=True)
            self._experiment = RunCSVWriter(log_dir=self.log_dir)
        return self._experiment


__all__ = ["RunCSVLogger", "RunCSVWriter"]

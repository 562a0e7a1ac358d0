"""A data config that points at no data, refused before anything runs, with the fix
(:func:`check_data`)."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from deepcad_lit.cad.errors import UsageError


SPLIT_NAME = "train_val_test_split.json"

SPLITS = ("train", "validation", "test")


def check_data(data: Mapping) -> None:
    """A UsageError with the fix where the data config points at no data: ``root`` without
    ``vectors.h5`` or ``cad_vec/`` (and nothing to make them from), or no split file.

    Data made on first use (``generate``, or ``convert_from`` until its ``report.json``
    exists) is checked for its source only."""
    root = Path(str(data.get("root")))
    if data.get("generate"):
        return
    source = data.get("convert_from")
    converting = bool(source) and not (root / "report.json").is_file()
    if converting and not Path(str(source)).exists():
        raise UsageError(f"no data at {root}, and nothing to convert it from: its JSON "
                         f"source {source} does not exist",
                         "data.convert_from=DIR (a folder of JSON files), or data=deepcad "
                         "data.root=DIR for vectors you have")
    store = data.get("store")
    if store and not Path(str(store)).exists():
        raise UsageError(f"no vector store at data.store={store}",
                         "data.store=PATH of a packed .h5 or a folder with cad_vec/, or "
                         "data.store=null to read data.root")
    if not converting and not store and not (root / "vectors.h5").is_file() \
            and not (root / "cad_vec").is_dir():
        what = "does not exist" if not root.exists() else "has no vectors.h5, no cad_vec/"
        raise UsageError(
            f"no data at {root} (the folder {what})",
            "download the DeepCAD release's data.tar, unpack it and pass its data folder "
            "(the one with cad_vec/ and train_val_test_split.json): data=deepcad "
            f"data.root=DIR/data; or convert JSON into {root}: python -m deepcad_lit "
            f"task=convert source=JSON_DIR out={root}")
    override = data.get("split_override")
    if isinstance(override, Mapping) and all(name in override for name in SPLITS):
        return
    split = Path(str(data.get("split_file") or root / SPLIT_NAME))
    if not split.is_file() and not isinstance(override, str):
        raise UsageError(f"no split file {split}",
                         f"the release's train_val_test_split.json belongs in {root}, or "
                         "name it: data.split_file=PATH")

"""Vector files in the release's layout."""

from __future__ import annotations

import numpy as np
import pytest

from deepcad_lit.cad import CADFormatError, load_json, read_vec, write_vec


def test_write_then_read_is_exact(tmp_path, reference_dir):
    for path in sorted((reference_dir / "cad_json").glob("*.json"))[:10]:
        vec = load_json(path).to_vector()
        out = tmp_path / "cad_vec" / "0000" / f"{path.stem}.h5"
        write_vec(out, vec)
        np.testing.assert_array_equal(read_vec(out), vec)
    assert not list(tmp_path.rglob(".tmp-*")), "no temp files left behind"


def test_corrupt_or_wrong_files_name_the_file(tmp_path):
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not an hdf5 file")
    with pytest.raises(CADFormatError, match="bad.h5"):
        read_vec(bad)
    with pytest.raises(CADFormatError, match="missing.h5"):
        read_vec(tmp_path / "missing.h5")
    with pytest.raises(ValueError):
        write_vec(tmp_path / "x.h5", np.zeros((3, 4), dtype=int))


NON_FINITE = {"NaN": np.nan, "Infinity": np.inf, "-Infinity": -np.inf}


def _cells(vec: np.ndarray) -> list[tuple[int, int]]:
    """(row, column) of every kind of field: the command, and each parameter in a row whose
    command uses it (the first such row; row 0 where no row does)."""
    from deepcad_lit.cad import macro as M
    cells = [(0, 0)]
    for k in range(M.N_ARGS):
        rows = np.flatnonzero(M.CMD_ARGS_MASK[vec[:, 0], k])
        cells.append((int(rows[0]) if len(rows) else 0, k + 1))
    return cells


def test_non_finite_values_of_a_float_vector_file_are_named(deepcad_json_dir, tmp_path):
    """A vector stored as floats with NaN / +inf / -inf in any column of a real model: every
    reader of vector files raises a CADFormatError naming the file, the dataset, the row (its
    command) and the column, instead of casting it to an arbitrary level."""
    import h5py

    from deepcad_lit.cad import macro as M
    from deepcad_lit.cad.artifacts import read_vector_file
    from deepcad_lit.cad.render import render_item
    from deepcad_lit.cad.workers import build_and_sample
    from deepcad_lit.data.results import read_prediction

    vec = load_json(deepcad_json_dir / "00010053.json").to_vector("release")
    assert {M.LINE_IDX, M.ARC_IDX, M.CIRCLE_IDX, M.EXT_IDX} <= set(vec[:, 0].tolist())
    for row, col in _cells(vec):
        name = "command" if col == 0 else M.PARAM_NAMES[col - 1]
        for spelled, value in NON_FINITE.items():
            bad = vec.astype(np.float64)
            bad[row, col] = value
            path = tmp_path / f"r{row}c{col}.h5"
            with h5py.File(path, "w") as f:
                f.create_dataset("vec", data=bad)
                f.create_dataset("out_vec", data=bad)
                f.create_dataset("gt_vec", data=vec.astype(np.float64))
            command = "" if col == 0 else f" ({M.COMMANDS[vec[row, 0]]})"
            for dataset, read in (("vec", read_vec), ("out_vec", read_vector_file),
                                  ("out_vec", read_prediction),
                                  ("vec", lambda p: render_item(str(p), 16)),
                                  ("vec", lambda p: build_and_sample(str(p), 16))):
                with pytest.raises(CADFormatError) as info:
                    read(path)
                assert str(info.value) == (f"{path}: non-finite number {spelled} in "
                                           f"{dataset} row {row}{command}, column {name}")
    # the same vector as floats without them reads back exactly
    good = tmp_path / "good.h5"
    with h5py.File(good, "w") as f:
        f.create_dataset("vec", data=vec.astype(np.float64))
    np.testing.assert_array_equal(read_vec(good), vec)


def test_a_packed_store_of_floats_with_nan_is_named(deepcad_json_dir, tmp_path):
    import h5py

    from deepcad_lit.cad import macro as M
    from deepcad_lit.data.store import PackedStore

    from conftest import convert_vectors

    vecs = list(convert_vectors(sorted(deepcad_json_dir.glob("*.json"))[:8]).values())[:3]
    packed = np.stack([M.pad_vector(v) for v in vecs]).astype(np.float32)
    e1 = M.COL["e1"]
    ext_row = int(np.flatnonzero(vecs[1][:, 0] == M.EXT_IDX)[0])
    packed[1, ext_row, e1] = np.inf
    path = tmp_path / "vectors.h5"
    with h5py.File(path, "w") as f:
        f.create_dataset("vecs", data=packed)
        f.create_dataset("ids", data=np.array([b"0001/a", b"0001/b", b"0001/c"]))
    with pytest.raises(CADFormatError, match=rf"vectors\.h5\[0001/b\]: non-finite number "
                                             rf"Infinity in vecs row {ext_row} \(Ext\), "
                                             "column e1"):
        PackedStore(path)

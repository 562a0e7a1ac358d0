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

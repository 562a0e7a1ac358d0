"""Vector stores: the cad_vec tree and the packed file give the same vectors; bad files are
CADFormatErrors naming the file. Real data: the 70 reference models of ../shared/data."""

from __future__ import annotations

import re
import shutil

import h5py
import numpy as np
import pytest

from deepcad_lit.cad import CADFormatError, macro as M, read_vec, write_vec
from deepcad_lit.data.convert import convert_tree, pack_tree, pack_vectors
from deepcad_lit.data.store import (PACKED_NAME, PackedStore, TreeStore, open_store,
                                    validate_vector)


@pytest.fixture(scope="module")
def reference_store(reference_dir, tmp_path_factory):
    """The reference JSON converted (tree + packed) into a temporary folder."""
    out = tmp_path_factory.mktemp("store") / "reference"
    report = convert_tree(reference_dir / "cad_json", out, workers=1, progress=False)
    assert report["converted"] > 0
    return out


@pytest.fixture
def release_download(reference_dir, tmp_path):
    """A folder laid out as the release's download: data/cad_vec/XXXX/ID.h5 (its own files)."""
    root = tmp_path / "data"
    for path in sorted((reference_dir / "cad_vec").glob("*.h5")):
        dest = root / "cad_vec" / path.stem[:4] / path.name
        dest.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, dest)
    return root


def test_tree_and_packed_stores_agree(reference_store):
    tree, packed = open_store(reference_store), open_store(reference_store / PACKED_NAME)
    assert isinstance(tree, TreeStore) and isinstance(packed, PackedStore)
    assert tree.ids == packed.ids == sorted(tree.ids) and len(tree) == len(packed) > 0
    for mid in tree.ids:
        a, b = tree.get(mid), packed.get(mid)
        assert a.dtype == b.dtype == np.int64 and a.ndim == 2 and a.shape[1] == M.N_COLS
        assert a[-1, 0] == M.EOS_IDX and (a[:-1, 0] != M.EOS_IDX).all()   # unpadded
        assert np.array_equal(a, b), mid
        assert mid in tree and mid in packed
    assert "0000/00000000" not in tree and "0000/00000000" not in packed


def test_release_download_reads_unchanged(release_download, reference_store, reference_dir):
    store = open_store(release_download)
    assert len(store) == len(list((reference_dir / "cad_vec").glob("*.h5")))
    converted = open_store(reference_store / PACKED_NAME)
    # The release's own vectors are what our conversion wrote (the CAD core's promise), and
    # the store hands them out as they are in the files.
    for mid in store.ids:
        vec = store.get(mid)
        assert np.array_equal(vec, read_vec(reference_dir / "cad_vec" / f"{mid[5:]}.h5"))
        assert np.array_equal(vec, converted.get(mid)), mid
    # Also the cad_vec folder itself.
    assert open_store(release_download / "cad_vec").ids == store.ids


def test_bad_vector_files_name_the_file(release_download):
    store = open_store(release_download)
    first, second, third = store.ids[:3]
    broken = store.file(first)
    broken.write_bytes(b"not an hdf5 file")
    with pytest.raises(CADFormatError, match=re.escape(str(broken))):
        store.get(first)
    bad_cmd = read_vec(store.file(second))
    bad_cmd[0, 0] = 9
    write_vec(store.file(second), bad_cmd)
    with pytest.raises(CADFormatError, match="command index") as info:
        store.get(second)
    assert info.value.source == str(store.file(second))
    too_long = np.concatenate([read_vec(store.file(third))] * 30)
    write_vec(store.file(third), too_long)
    with pytest.raises(CADFormatError, match="rows"):
        store.get(third)
    missing = store.file("0001/99999999")
    with pytest.raises(CADFormatError, match=re.escape(str(missing))):
        store.get("0001/99999999")
    # The others are unaffected.
    assert store.get(store.ids[3]).shape[1] == M.N_COLS


def test_bad_packed_file_names_the_file(tmp_path, reference_store):
    garbage = tmp_path / "garbage.h5"
    garbage.write_bytes(b"\x00" * 100)
    with pytest.raises(CADFormatError, match=re.escape(str(garbage))):
        open_store(garbage)
    wrong = tmp_path / "wrong.h5"
    with h5py.File(wrong, "w") as f:
        f["vecs"] = np.zeros((3, 10, 17), dtype=np.int16)
        f["ids"] = np.array([b"a", b"b", b"c"])
    with pytest.raises(CADFormatError, match="shape"):
        open_store(wrong)
    packed = open_store(reference_store / PACKED_NAME)
    with pytest.raises(CADFormatError, match="no vector for id"):
        packed.get("0001/99999999")
    # A vector outside the format is found on opening, named by file and id.
    ids = packed.ids[:3]
    vecs = [packed.get(i) for i in ids]
    vecs[1] = vecs[1].copy()
    vecs[1][0, 1 + M.ARG["x"]] = 300
    pack_vectors(tmp_path / "bad.h5", ids, vecs)
    with pytest.raises(CADFormatError, match=re.escape(f"bad.h5[{ids[1]}]")):
        open_store(tmp_path / "bad.h5")


def test_packed_store_without_lengths(tmp_path, reference_store):
    """A packed file of another tool, without ``lengths``: cut after the first EOS."""
    tree = open_store(reference_store)
    path = pack_vectors(tmp_path / "p.h5", tree.ids, [tree.get(i) for i in tree.ids])
    with h5py.File(path, "a") as f:
        del f["lengths"]
    packed = PackedStore(path)
    for mid in tree.ids:
        assert np.array_equal(packed.get(mid), tree.get(mid))


def test_pack_tree_and_validation(tmp_path, release_download):
    dest = pack_tree(release_download, tmp_path / "all.h5")
    assert open_store(dest).ids == open_store(release_download).ids
    with h5py.File(dest, "r") as f:
        assert f["vecs"].dtype == np.int16
    too_long = np.zeros((M.MAX_TOTAL_LEN + 1, M.N_COLS), dtype=np.int64)
    with pytest.raises(ValueError):
        pack_vectors(tmp_path / "x.h5", ["0001/x"], [too_long])
    assert not (tmp_path / "x.h5").exists()
    row = M.eos_row()[None]
    assert validate_vector(row, "x").dtype == np.int64
    bad = row.copy()
    bad[0, 5] = M.ARGS_DIM
    with pytest.raises(CADFormatError, match="parameter"):
        validate_vector(bad, "x")
    with pytest.raises(CADFormatError, match="shape"):
        validate_vector(np.zeros((3, 16)), "x")


def test_open_store_missing(tmp_path):
    with pytest.raises(FileNotFoundError):
        open_store(tmp_path / "nothing")
    with pytest.raises(FileNotFoundError, match="cad_vec"):
        open_store(tmp_path)

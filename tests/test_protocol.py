"""The scoring protocols: the release's (the tables') and the strict reading.

- the release's segment rules at the vector level (``release_rows``) on hand-made vectors;
- the release's own figures on ``release_protocol/``: ACC_cmd and ACC_param exactly, the
  invalid count up to kernel differences, file by file;
- one checkpoint, one ACC: Lightning's test and ``task=evaluate_ae`` agree (both protocols);
- ``task=reconstruct`` writes the decoder's raw rows, and an older file cut at its own EOS
  is recognised.
"""

from __future__ import annotations

import json
import shutil
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from deepcad_lit.cad import CADFormatError, macro as M, read_vec
from deepcad_lit.cad.sequence import release_rows
from deepcad_lit.data.results import (Prediction, prediction_rows, read_prediction,
                                      scored_rows, solid_rows, write_prediction)

from test_train_cli import compose_run, procedural_root  # noqa: F401 (fixture)


def row(cmd: int, **params: int) -> np.ndarray:
    r = np.full(M.N_COLS, M.PAD_VAL, dtype=np.int64)
    r[0] = cmd
    for name, value in params.items():
        r[M.COL[name]] = value
    return r


SOL, EOS = row(M.SOL_IDX), row(M.EOS_IDX)
EXT = row(M.EXT_IDX, theta=128, phi=128, gamma=128, p_x=128, p_y=128, p_z=128, s=64, e1=160,
          e2=128, b=M.NEW_BODY, u=M.ONE_SIDED)
CIRCLE = row(M.CIRCLE_IDX, x=128, y=160, r=32)
LINES = [row(M.LINE_IDX, x=160, y=128), row(M.LINE_IDX, x=160, y=160),
         row(M.LINE_IDX, x=128, y=160), row(M.LINE_IDX, x=128, y=128)]


def vec(*rows) -> np.ndarray:
    out = []
    for r in rows:
        out.extend(r if isinstance(r, list) else [r])
    return np.stack(out)


# --- the segment rules ------------------------------------------------------------------

def test_a_well_formed_vector_is_its_own_release_rows(reference_dir):
    for path in sorted((reference_dir / "cad_vec").glob("*.h5")):
        v = read_vec(path)
        np.testing.assert_array_equal(release_rows(v), v, err_msg=path.stem)
        np.testing.assert_array_equal(release_rows(v[:-1]), v)      # the release's cut
        np.testing.assert_array_equal(solid_rows(M.pad_vector(v), len(v) - 1), v)


def test_dangling_sketch_rows_are_ignored():
    good = vec(SOL, CIRCLE, EXT, EOS)
    np.testing.assert_array_equal(release_rows(vec(SOL, CIRCLE, EXT, SOL, LINES)), good)
    np.testing.assert_array_equal(release_rows(vec(SOL, CIRCLE, EXT, EOS, SOL, CIRCLE)), good)


def test_a_profile_stops_at_its_first_eos_and_empty_loops_are_dropped():
    # rows after the EOS up to the Ext row are not part of the profile
    np.testing.assert_array_equal(release_rows(vec(SOL, CIRCLE, EOS, LINES, SOL, CIRCLE, EXT)),
                                  vec(SOL, CIRCLE, EXT, EOS))
    # SOL SOL ...: the empty loop goes; SOL at the profile's end too
    np.testing.assert_array_equal(release_rows(vec(SOL, SOL, LINES, SOL, EXT)),
                                  vec(SOL, LINES, EXT, EOS))
    # every loop empty: SOL + Ext stay, and the decoder rejects the empty profile
    empty = release_rows(vec(SOL, EOS, CIRCLE, EXT))
    np.testing.assert_array_equal(empty, vec(SOL, EXT, EOS))
    from deepcad_lit.cad import CADSequence
    with pytest.raises(CADFormatError, match="empty profile"):
        CADSequence.from_vector(empty)


def test_a_segment_that_does_not_start_with_sol_is_invalid():
    for bad, first in ((vec(SOL, CIRCLE, EXT, EXT), "Ext"),
                       (vec(SOL, CIRCLE, EXT, EOS, SOL, CIRCLE, EXT), "EOS"),
                       (vec(CIRCLE, EXT), "Circle")):
        with pytest.raises(CADFormatError,
                           match=f"a segment that does not start with SOL: {first}"):
            release_rows(bad, "model.h5")
    # no Ext at all: no extrusion (the builder says so)
    np.testing.assert_array_equal(release_rows(vec(SOL, CIRCLE, EOS)), vec(EOS))


def test_the_two_protocols_read_one_prediction_differently():
    """A prediction that ends early (its EOS before the ground truth's length) and then goes
    on: the release protocol scores and builds the rows after its EOS, the strict reading
    does not; a dangling sketch is ignored by one and invalid for the other."""
    gt = vec(SOL, CIRCLE, EXT, SOL, LINES, EXT, EOS)                 # 9 rows before its EOS
    out = M.pad_vector(vec(SOL, CIRCLE, EXT, SOL, LINES, EOS))       # a dangling sketch
    n = len(gt) - 1
    assert len(scored_rows(out, n, "release")) == n                   # cut at the gt's length
    np.testing.assert_array_equal(scored_rows(out, n, "strict"), out[:9])   # at its own EOS
    np.testing.assert_array_equal(solid_rows(out, n, "release"), vec(SOL, CIRCLE, EXT, EOS))
    np.testing.assert_array_equal(solid_rows(out, n, "strict"), out[:9])
    pred = Prediction("0000/x", out, gt, Path("x.h5"))
    assert isinstance(prediction_rows(pred, "release")[1], np.ndarray)
    with pytest.raises(ValueError, match="protocol"):
        scored_rows(out, n, "lenient")


def test_evaluate_scores_each_protocol(tmp_path):
    """Two predictions of one ground truth, each invalid by one protocol only: (a) an early
    EOS, then rows that complete the model -- the release protocol scores them (ACC) but
    its segment after the EOS does not start with SOL; the strict reading stops at the EOS
    (a valid one-extrusion model, 3 of 9 commands right). (b) a dangling sketch, then EOS:
    the release protocol ignores the sketch; for the strict reading it is invalid."""
    from deepcad_lit.tasks.evaluate_ae import evaluate_predictions, table_lines

    gt = vec(SOL, CIRCLE, EXT, SOL, LINES, EXT, EOS)                 # 9 rows before its EOS
    write_prediction(tmp_path, "0000/a", M.pad_vector(vec(SOL, CIRCLE, EXT, EOS, LINES, EXT)),
                     gt)
    write_prediction(tmp_path, "0000/b", M.pad_vector(vec(SOL, CIRCLE, EXT, SOL, LINES, EOS)),
                     gt)
    preds = [read_prediction(tmp_path / f"0000_{x}.h5") for x in "ab"]
    report = evaluate_predictions(preds, gt_points="vec", workers=0,
                                  protocols=("release", "strict"))
    release, strict = (report["protocols"][p] for p in ("release", "strict"))
    assert report["summary"] is release["summary"]
    assert release["summary"]["protocol"] == "release" and strict["summary"]["protocol"] == "strict"
    assert [r["acc_cmd"] for r in release["rows"]] == pytest.approx([8 / 9, 8 / 9])
    assert [r["acc_cmd"] for r in strict["rows"]] == pytest.approx([3 / 9, 8 / 9])
    assert release["summary"]["acc_cmd"] == pytest.approx(8 / 9)
    assert strict["summary"]["acc_cmd"] == pytest.approx(11 / 18)
    assert [r["valid"] for r in release["rows"]] == [False, True]
    assert [r["valid"] for r in strict["rows"]] == [True, False]
    assert release["rows"][0]["reason"] == \
        "row 3: a segment that does not start with SOL: EOS, its rows 3..8"
    assert strict["rows"][1]["reason"] == "sketch rows after the last extrusion"
    lines = table_lines("Ours", release["summary"], beside=[strict["summary"]])
    assert lines[2].startswith("| Ours (release protocol) | 88.89 |")
    assert lines[3].startswith("| Ours (strict) | 61.11 |")
    # over all models: one of two invalid is half, so no median (null, "-" in the table);
    # the close share counts the valid one if its CD is within 20 x 10^-3, of both models
    for report in (release, strict):
        s = report["summary"]
        (cd,) = [r["cd_x1e3"] for r in report["rows"] if r["valid"]]
        assert s["cd_median_x1e3"] == pytest.approx(cd)
        assert s["cd_median_all_x1e3"] is None
        assert s["close"] == (cd <= 20.0) and s["close_share"] == pytest.approx(s["close"] / 2)
        assert [r["close"] for r in report["rows"]] == [r["valid"] and cd <= 20.0
                                                        for r in report["rows"]]
    assert lines[2].split("|")[6].strip() == "-"


# --- the release's own figures ----------------------------------------------------------

@pytest.fixture(scope="module")
def release_protocol(shared_data):
    folder = shared_data / "deepcad" / "release_protocol"
    if not (folder / "expected.json").is_file():
        pytest.skip(f"{folder} has no expected.json")
    return folder, json.loads((folder / "expected.json").read_text())["predictions"]


# What the release's exception means, where the vector (not the kernel) decides it.
FORMAT_FAILURES = {"AssertionError": "a segment that does not start with SOL",
                   "IndexError": "empty result"}


def test_release_protocol_reproduces_the_releases_figures(release_protocol):
    """ACC_cmd / ACC_param exactly; the invalid count 14 up to kernel differences (our
    builder checks BRepCheck, the release's does not: its 5 "ok(brep-invalid)" files may be
    invalid here); every failure the vector decides (the release's AssertionError: a
    segment not starting with SOL; IndexError: no extrusion) the same file by file."""
    from deepcad_lit.cad.workers import failure_class
    from deepcad_lit.data.results import load_predictions
    from deepcad_lit.tasks.evaluate_ae import evaluate_predictions

    folder, expected = release_protocol
    preds, unreadable = load_predictions(folder / "predictions")
    assert not unreadable and len(preds) == expected["files"] == 69
    report = evaluate_predictions(preds, gt_points="vec", workers=2, timeout=60)
    s = report["summary"]
    assert s["protocol"] == "release"
    assert s["acc_cmd"] == pytest.approx(expected["acc_cmd"], abs=1e-9)
    assert s["acc_param"] == pytest.approx(expected["acc_param"], abs=1e-9)
    verdicts = expected["per_file"]
    brep_invalid = sum(v == "ok(brep-invalid)" for v in verdicts.values())
    assert brep_invalid == 5
    assert abs(s["invalid"] - expected["invalid"]) <= brep_invalid
    differ = []
    for r in report["rows"]:
        theirs = verdicts[Path(r["file"]).name]
        ours = "ok" if r["valid"] else f"invalid: {r['reason']}"
        exception = theirs.split(": ", 1)[1] if theirs.startswith("invalid") else None
        if exception in FORMAT_FAILURES:
            assert not r["valid"] and failure_class(r["reason"]) == FORMAT_FAILURES[exception], \
                (r["file"], theirs, ours)
        if r["valid"] != theirs.startswith("ok"):
            differ.append((Path(r["file"]).name, theirs, ours))
    print(f"release protocol on release_protocol/: invalid {s['invalid']} of {s['models']} "
          f"(the release: {expected['invalid']}); files whose verdict differs: {differ}")
    # measured: one file differs (0001_00017403: two consecutive Line rows to the same
    # point; the release's edge builder raises on the zero-length line, ours drops it)
    assert len(differ) <= 2, differ


# --- one checkpoint, one ACC ------------------------------------------------------------

N_TEST = 24


def train_tiny(procedural_root: Path, base: Path, epochs: int):
    """A tiny autoencoder trained ``epochs`` epochs (8 steps each) on procedural models:
    (data root, data overrides, its best checkpoint). The data: the 60 procedural models with
    a test split of ``N_TEST`` of them (train and test overlap: it is the plumbing that is
    compared)."""
    from deepcad_lit.tasks import train

    root = base / "data"
    root.mkdir()
    shutil.copy(procedural_root / "vectors.h5", root / "vectors.h5")
    split = json.loads((procedural_root / "train_val_test_split.json").read_text())
    ids = [i for part in ("train", "validation", "test") for i in split[part]]
    (root / "train_val_test_split.json").write_text(json.dumps(
        {"train": ids, "validation": ids[:8], "test": ids[-N_TEST:]}))
    data = ["data=deepcad", f"data.root={root}", "data.batch_size=8", "data.num_workers=0"]
    cfg = compose_run(["task=train", *data, "model=autoencoder_tiny", "logger=none",
                       "callbacks=model_checkpoint", f"trainer.max_epochs={epochs}",
                       "test=false", "trainer.precision=32-true", "seed=0"], base / "train")
    result = train.run(cfg)
    return root, data, Path(result["best_checkpoint"])


@pytest.fixture(scope="session")
def trained_ae(procedural_root, tmp_path_factory):  # noqa: F811 (the fixture imported above)
    """The tiny autoencoder after 16 steps (its commands barely depend on z yet)."""
    return train_tiny(procedural_root, tmp_path_factory.mktemp("protocol"), 2)


@pytest.fixture(scope="session")
def trained_ae_longer(procedural_root, tmp_path_factory):  # noqa: F811
    """The tiny autoencoder after 48 steps: a few of its reconstructions nearly build."""
    return train_tiny(procedural_root, tmp_path_factory.mktemp("protocol_longer"), 6)


def ending_early(ckpt: Path, root: Path, out: Path, flips: int = 5) -> Path:
    """``ckpt`` with its EOS logit raised just enough that its ``flips`` least confident
    rows inside the test models (not their first row, nor their last before the ground
    truth's EOS) become EOS: predictions that end before the ground truth's length and go on
    after their EOS, where the two protocols (and a cut at the prediction's own EOS, the old
    result files) differ."""
    import torch

    from deepcad_lit.data.datamodule import CADDataModule
    from deepcad_lit.lit import CADAutoencoder

    model = CADAutoencoder.load_from_checkpoint(ckpt, map_location="cpu").eval()
    dm = CADDataModule(root=str(root), batch_size=8, num_workers=0)
    dm.setup("test")
    margins = []
    with torch.no_grad():
        for batch in dm.test_dataloader():
            logits = model.net.command_logits(model.net.decode_hidden(
                model.encode(batch["command"], batch["args"])))
            n = ((batch["command"] == M.EOS_IDX).cumsum(1) == 0).sum(1, keepdim=True)
            index = torch.arange(logits.shape[1]).unsqueeze(0)
            inner = (index >= 1) & (index < n - 1)
            other = logits.clone()
            other[..., M.EOS_IDX] = -torch.inf
            margins.append((other.amax(-1) - logits[..., M.EOS_IDX])[inner])
    margins = torch.cat(margins)
    delta = float(margins.kthvalue(min(flips, len(margins))).values)
    state = torch.load(ckpt, map_location="cpu")
    state["state_dict"]["net.command_head.bias"][M.EOS_IDX] += delta + 1e-4
    torch.save(state, out)
    return out


def test_lightning_test_and_evaluate_ae_give_one_acc(trained_ae, tmp_path):
    """The acceptance item: for one checkpoint, Lightning's test and task=evaluate_ae print
    the same ACC_cmd and ACC_param (release protocol), and the same strict figures beside.
    The checkpoint's predictions end early and go on, so the protocols differ on it (and a
    prediction cut at its own EOS, the old result files, would not give Lightning's ACC)."""
    from deepcad_lit.tasks import evaluate_ae, train

    root, data, best = trained_ae
    ckpt = ending_early(best, root, tmp_path / "early.ckpt")
    # Lightning's test under bf16 autocast: its ACC still decodes as task=reconstruct does
    tested = train.run(compose_run(["task=train", *data, "model=autoencoder_tiny",
                                    "logger=none", "callbacks=none", "+train=false",
                                    "test=true", f"ckpt_path={ckpt}",
                                    "trainer.precision=bf16-mixed"], tmp_path / "test"))
    metrics = tested["metrics"]
    cfg = compose_run(["task=evaluate_ae", *data, f"ckpt={ckpt}", "gt_points=vec",
                       "workers=2", "progress=false", "cache_dir=null"], tmp_path / "eval")
    s = evaluate_ae.run(cfg)
    strict = json.loads((tmp_path / "eval" / "metrics.json").read_text())["protocols"]["strict"]
    print(f"ACC_cmd: Lightning {metrics['test/acc_cmd']:.6f}, evaluate_ae {s['acc_cmd']:.6f}; "
          f"strict: Lightning {metrics['test/acc_cmd_strict']:.6f}, evaluate_ae "
          f"{strict['acc_cmd']:.6f}")
    assert s["models"] == N_TEST and s["protocol"] == "release"
    assert s["acc_cmd"] == pytest.approx(metrics["test/acc_cmd"], abs=1e-6)
    assert s["acc_param"] == pytest.approx(metrics["test/acc_param"], abs=1e-6)
    assert strict["acc_cmd"] == pytest.approx(metrics["test/acc_cmd_strict"], abs=1e-6)
    assert strict["acc_param"] == pytest.approx(metrics["test/acc_param_strict"], abs=1e-6)
    assert abs(s["acc_cmd"] - strict["acc_cmd"]) > 1e-3         # the protocols do differ here
    # the files hold the decoder's raw rows, so the release protocol can read past its EOS
    files = sorted((tmp_path / "eval" / "predictions").glob("*.h5"))
    assert len(files) == N_TEST
    for path in files:
        pred = read_prediction(path)
        assert pred.out_vec.shape == (M.MAX_TOTAL_LEN, M.N_COLS) and pred.decode == "argmax"


def test_an_older_result_file_cut_at_its_own_eos_is_recognised(tmp_path):
    gt = vec(SOL, CIRCLE, EXT, SOL, LINES, EXT, EOS)
    old = tmp_path / "old.h5"
    import h5py
    with h5py.File(old, "w") as f:                     # an older task=reconstruct's layout
        f.create_dataset("out_vec", data=vec(SOL, CIRCLE, EXT, EOS))
        f.create_dataset("gt_vec", data=gt)
        f.attrs["id"] = "0000/old"
    assert read_prediction(old).cut_at_own_eos
    write_prediction(tmp_path, "0000/new", M.pad_vector(vec(SOL, CIRCLE, EXT, EOS)), gt)
    new = read_prediction(tmp_path / "0000_new.h5")
    assert not new.cut_at_own_eos and new.attrs["out_rows"] == "raw"
    assert Counter(new.out_vec[:, 0].tolist())[M.EOS_IDX] == M.MAX_TOTAL_LEN - 3


# --- generation: decoded latents built by the release's rules, the strict count beside ------

def _dangling(v: np.ndarray) -> np.ndarray:
    """A real model with its first loop repeated after its last extrusion (a dangling
    sketch, what a decoder often makes)."""
    body = v[: int(np.flatnonzero(v[:, 0] == M.EOS_IDX)[0])]
    sols = np.flatnonzero(body[:, 0] == M.SOL_IDX)
    ends = np.flatnonzero(np.isin(body[:, 0], [M.SOL_IDX, M.EXT_IDX]))
    stop = ends[ends > sols[0]][0]
    return np.concatenate([body, body[sols[0]:stop], M.eos_row()[None]])


def test_generated_rows_by_either_protocol():
    from deepcad_lit.cad.sequence import generated_rows, strict_reason

    good = vec(SOL, CIRCLE, EXT, EOS)
    padded = M.pad_vector(vec(SOL, CIRCLE, EXT, EOS, SOL, LINES, EXT))   # rows after EOS
    for v in (good, padded, vec(SOL, CIRCLE, EXT)):                      # ... or no EOS
        for protocol in ("release", "strict"):
            np.testing.assert_array_equal(generated_rows(v, protocol), good)
        assert strict_reason(v) is None                  # one reading: one verdict
    dangling = vec(SOL, CIRCLE, EXT, SOL, LINES, EOS)
    np.testing.assert_array_equal(generated_rows(dangling, "release"), good)
    np.testing.assert_array_equal(generated_rows(dangling, "strict"), dangling)
    assert strict_reason(dangling) == "sketch rows after the last extrusion"
    empty_loop = vec(SOL, SOL, CIRCLE, EXT, EOS)
    np.testing.assert_array_equal(generated_rows(empty_loop, "release"), good)
    assert "empty profile or loop" in strict_reason(empty_loop)
    no_sol = vec(SOL, CIRCLE, EXT, CIRCLE, EXT, EOS)
    with pytest.raises(CADFormatError, match="does not start with SOL"):
        generated_rows(no_sol, "release", "g.h5")
    assert "curve before any SOL" in strict_reason(no_sol)
    with pytest.raises(ValueError, match="protocol"):
        generated_rows(good, "lenient")


def test_the_strict_verdict_without_a_second_build_is_the_built_one(deepcad_json_dir):
    """What the strict count beside the release's relies on: a generated vector is valid
    read strictly iff it reads the release's rows and they build. Checked against real
    builds of real models, whole, with a dangling sketch, with an empty loop, without EOS."""
    from conftest import convert_vectors

    from deepcad_lit.cad import InvalidSolidError, build_solid
    from deepcad_lit.cad.sequence import generated_rows, strict_reason

    def builds(v) -> bool:
        try:
            build_solid(v)
            return True
        except (CADFormatError, InvalidSolidError):
            return False

    vecs = list(convert_vectors(sorted(deepcad_json_dir.glob("*.json"))[:12]).values())[:5]
    cases = []
    for v in vecs:
        sol = int(np.flatnonzero(v[:, 0] == M.SOL_IDX)[0])
        cases += [v, _dangling(v), v[:-1], np.insert(v, sol, SOL, axis=0)]
    seen = Counter()
    for v in cases:
        release_ok = builds(generated_rows(v, "release"))
        strict_ok = builds(generated_rows(v, "strict"))
        reason = strict_reason(v)
        assert strict_ok == (reason is None and release_ok)
        seen[(release_ok, strict_ok)] += 1
    assert seen[(True, False)] >= 5 and seen[(True, True)] >= 5      # both kinds were there

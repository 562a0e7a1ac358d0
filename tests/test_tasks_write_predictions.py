"""The one write-predictions loop of task=reconstruct and task=evaluate_pc2cad: a result file
per test model, the stored vector as its ground truth, the rows a resume skips left alone,
and each task's decode (the autoencoder's, the point-cloud encoder's) fed only the kept rows."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import torch

from deepcad_lit.cad import macro as M
from deepcad_lit.cad import parse_json
from deepcad_lit.data import procedural as P
from deepcad_lit.data.results import prediction_filename, read_prediction
from deepcad_lit.tasks.evaluate_pc2cad import predict
from deepcad_lit.runs.reconstruction import write_predictions

N = 5


def _vectors() -> dict[str, np.ndarray]:
    return {P.model_id(i): parse_json(P.generate_model(P.model_rng(4, i))).to_vector("release")
            for i in range(N)}


def _padded(vec: np.ndarray) -> np.ndarray:
    """``vec`` padded with EOS rows to the decoder's 60 rows (what a decoder returns)."""
    pad = np.tile(np.array([M.EOS_IDX] + [M.PAD_VAL] * (M.N_COLS - 1)),
                  (M.MAX_TOTAL_LEN - len(vec), 1))
    return np.concatenate([vec, pad])


class _Data:
    """A datamodule's test loader (batches of 2: ids, the rows as tensors, a point cloud per
    model whose first value is the model's index) and its store."""

    def __init__(self, vectors):
        self.vectors = vectors
        ids = list(vectors)
        rows = torch.from_numpy(np.stack([_padded(vectors[m]) for m in ids]))
        self.batches = [{"id": ids[k:k + 2], "command": rows[k:k + 2, :, 0],
                         "args": rows[k:k + 2, :, 1:],
                         "points": torch.arange(k, min(k + 2, len(ids)), dtype=torch.float32)
                         .view(-1, 1, 1).expand(-1, 8, 3)}
                        for k in range(0, len(ids), 2)]
        self.store = SimpleNamespace(get=lambda mid: self.vectors[mid])
        self.stages = []

    def setup(self, stage):
        self.stages.append(stage)

    def test_dataloader(self):
        return self.batches


def test_one_file_per_model_and_a_resume_skips_the_done(tmp_path):
    vectors = _vectors()
    data = _Data(vectors)
    ids = list(vectors)
    seen = []

    def decode_batch(batch, keep, gts):
        seen.append([batch["id"][k] for k in keep])
        assert torch.is_grad_enabled() is False
        rows = torch.cat([batch["command"][keep, :, None], batch["args"][keep]], -1).numpy()
        return rows[:, ::-1].copy(), [{"decode": "argmax", "k": int(k)} for k in keep]

    done = {prediction_filename(ids[1]), prediction_filename(ids[4])}
    written, skipped = write_predictions(data, tmp_path, decode_batch, "test", progress=False,
                                         done=done)
    assert (written, skipped) == (3, 2)
    assert seen == [[ids[0]], [ids[2], ids[3]]]                  # the last batch: all done
    assert sorted(p.name for p in tmp_path.glob("*.h5")) == sorted(
        prediction_filename(m) for m in (ids[0], ids[2], ids[3]))
    for mid in (ids[0], ids[2], ids[3]):
        pred = read_prediction(tmp_path / prediction_filename(mid))
        assert pred.id == mid
        np.testing.assert_array_equal(pred.gt_vec, vectors[mid])          # the store's vector
        np.testing.assert_array_equal(pred.out_vec, _padded(vectors[mid])[::-1])
        assert pred.attrs["k"] == ids.index(mid) % 2                      # its row in the batch


def test_evaluate_pc2cad_writes_each_decoder_s_output(tmp_path):
    vectors = _vectors()
    ids = list(vectors)
    fixed = _padded(vectors[ids[0]])

    class Encoder(torch.nn.Module):
        """The point-cloud path: z is the cloud's first value (the model's index); the
        autoencoder path: the input rows reversed."""

        def __init__(self):
            super().__init__()
            # its "z" is the input rows reversed, which the decoding below hands back as they are
            self.ae = SimpleNamespace(encode=lambda c, a: torch.cat([c[..., None], a], -1)
                                      .flip(1))
            self.decodes = []

        def forward(self, points):
            return points[:, 0, 0]

        def decode_vectors(self, z, decode="argmax"):
            self.decodes.append(decode)
            if z.dim() == 3:
                return z
            return torch.stack([torch.from_numpy(fixed) + int(v) for v in z])

    data = _Data(vectors)
    encoder = Encoder()
    report = predict(encoder, data, tmp_path / "pc", progress=False, decode="rules")
    assert set(encoder.decodes) == {"rules"}
    assert report == {"written": N, "out": str(tmp_path / "pc")} and data.stages == ["test"]
    for i, mid in enumerate(ids):
        pred = read_prediction(tmp_path / "pc" / prediction_filename(mid))
        np.testing.assert_array_equal(pred.out_vec, fixed + i)
        np.testing.assert_array_equal(pred.gt_vec, vectors[mid])
    predict(Encoder(), _Data(vectors), tmp_path / "ae", use_ae=True, progress=False)
    for mid in ids:
        pred = read_prediction(tmp_path / "ae" / prediction_filename(mid))
        np.testing.assert_array_equal(pred.out_vec, _padded(vectors[mid])[::-1])

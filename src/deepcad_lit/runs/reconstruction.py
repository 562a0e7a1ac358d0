"""A split reconstructed into result files: what ``task=reconstruct`` does (its module doc
says how, and what a result file holds), and what the main job and ``task=evaluate_pc2cad``
write their predictions with.

:func:`load_model` loads the autoencoder of a checkpoint; :func:`reconstruct` encodes and
decodes a split (:class:`Decode`: the argmax, or the first of the most probable vectors that
builds, :func:`first_valid`); :func:`write_predictions` writes one result file per model of a
split, skipping those done."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Collection
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from deepcad_lit.cad.errors import CADFormatError, UsageError
from deepcad_lit.data.results import (PROTOCOLS, RAW_ROWS, gt_length, prediction_filename,
                                      read_prediction, solid_rows, write_prediction)
from deepcad_lit.progress import progress_bar


DECODE_MODES = ("argmax", "valid")

#: the splits a reconstruction reads (``split=``): the test split (the tables'), or the
#: validation split (checkpoint selection, :mod:`.selection`)
SCORED_SPLITS = ("test", "validation")


def check_split(split: str) -> str:
    """``split`` if it is one of :data:`SCORED_SPLITS`, else a UsageError naming the key."""
    if split not in SCORED_SPLITS:
        raise UsageError(f"split={split!r} is not a split a reconstruction reads",
                         "split=test (the tables') or split=validation")
    return split


@dataclass
class Decode:
    """How ``reconstruct`` decodes: ``mode`` (:data:`DECODE_MODES`), and for ``valid`` the
    number of ``candidates`` (the argmax included), the ``protocol`` that judges a solid,
    and the build settings (those of the evaluation, so its cloud cache serves both)."""

    mode: str = "argmax"
    candidates: int = 8
    protocol: str = "release"
    n_points: int = 2000
    seed: int = 0
    workers: int | None = None
    timeout: float | None = 30.0
    cache_dir: str | None = None

    def __post_init__(self) -> None:
        if self.mode not in DECODE_MODES:
            raise UsageError(f"decode.mode={self.mode!r} is not a decode",
                             "decode.mode=argmax (the paper's) or decode.mode=valid")
        if self.protocol not in PROTOCOLS:
            raise UsageError(f"protocol={self.protocol!r} is not a scoring protocol",
                             "protocol=release or protocol=strict")
        if int(self.candidates) < 1:
            raise UsageError(f"decode.candidates={self.candidates}: at least 1 (the argmax)",
                             "decode.candidates=8")

    def attrs(self) -> dict:
        """The attributes a result file of this decode carries (and a resume compares)."""
        if self.mode == "argmax":
            return {"decode": "argmax"}
        return {"decode": self.mode, "candidates": int(self.candidates),
                "protocol": self.protocol}

    def matches(self, attrs: dict) -> bool:
        """Whether a file with ``attrs`` was written by this decode (and holds raw rows)."""
        return attrs.get("out_rows") == RAW_ROWS and all(
            attrs.get(k, "argmax" if k == "decode" else None) == v
            for k, v in self.attrs().items())


def first_valid(candidates: np.ndarray, counts: np.ndarray, gt_lens: list[int],
                decode: Decode, names: list[str] | None = None) -> tuple[np.ndarray, list[str]]:
    """The index of the first candidate of each model whose solid and cloud can be made,
    judged by ``decode.protocol`` (-1 where none can), and the last reason of each model
    that has none ("" otherwise).

    ``candidates`` (B, k, L, 17), ``counts`` (B,): how many of each model's are real;
    ``gt_lens``: the ground truths' rows before their EOS. Round r builds candidate r of
    every model still without a solid, in the fault-isolated workers (a crash or a hang is
    that candidate's failure)."""
    from deepcad_lit.cad.workers import sample_clouds

    n = len(candidates)
    chosen = np.full(n, -1, dtype=np.int64)
    reasons = [""] * n
    for r in range(candidates.shape[1]):
        items = {}
        for b in range(n):
            if chosen[b] >= 0 or r >= counts[b]:
                continue
            try:
                items[b] = solid_rows(candidates[b, r], gt_lens[b], decode.protocol,
                                      names[b] if names else None)
            except CADFormatError as e:
                reasons[b] = e.reason
        if not items:
            continue
        clouds = sample_clouds(items, n_points=decode.n_points, seed=decode.seed,
                               workers=decode.workers, timeout=decode.timeout,
                               cache_dir=decode.cache_dir)
        for b, result in clouds.items():
            if result.valid:
                chosen[b] = r
                reasons[b] = ""
            else:
                reasons[b] = result.reason or "invalid"
    return chosen, reasons


def reconstruct(model, datamodule, out: str | os.PathLike, device: str = "cpu",
                overwrite: bool = False, progress: bool = True,
                decode: Decode | None = None, split: str = "test") -> dict:
    """Encode and decode every model of ``split`` (:data:`SCORED_SPLITS`, default the test
    split); write their result files.

    ``model``: a CADAutoencoder (``reconstruct(command, args)`` -> release vectors
    (B, 60, 17), argmax decoding mapped back from its representation); ``datamodule``: a
    CADDataModule of the same representation (the split's loader and its ``store``, whose
    vectors are written as ``gt_vec``); ``decode``: :class:`Decode` (default: the argmax).
    Returns counts and timing (for ``decode.mode=valid`` also how many models kept the
    argmax, another candidate, or none that builds).
    """
    decode = decode or Decode()
    out = Path(out)
    datamodule.setup("test" if check_split(split) == "test" else "validate")
    if datamodule.representation.name != model.representation.name:
        raise UsageError(f"the checkpoint's representation {model.representation.name!r} is "
                         f"not the data's {datamodule.representation.name!r}",
                         f"data.representation={model.representation.name} (the "
                         "checkpoint's), or a checkpoint trained on this representation")
    if decode.mode == "valid" and not model.net.quantized:
        raise UsageError(f"decode.mode=valid needs a quantised representation, not "
                         f"{model.representation.name!r} (it regresses its parameters)",
                         "decode.mode=argmax for this checkpoint")
    model = model.to(device).eval()
    done = _done(out, decode) if out.is_dir() and not overwrite else set()
    kept = {"argmax": 0, "other": 0, "none": 0}

    def decode_batch(batch: dict, keep: list[int], gts: list[np.ndarray]):
        command = batch["command"][keep].to(device)
        args = batch["args"][keep].to(device)
        if decode.mode == "argmax":
            return model.reconstruct(command, args).cpu().numpy(), [decode.attrs()] * len(keep)
        mids = [batch["id"][k] for k in keep]
        preds, attrs = _decode_valid(model, command, args, gts, mids, decode)
        for a in attrs:
            kept["argmax" if a["candidate"] == 0 else
                 "none" if a["candidate"] < 0 else "other"] += 1
        return preds, attrs

    t0 = time.perf_counter()
    written, skipped = write_predictions(datamodule, out, decode_batch, "reconstruct",
                                         progress=progress, done=done, split=split)
    seconds = time.perf_counter() - t0
    report = {"written": written, "skipped": skipped, "seconds": seconds, "out": str(out),
              "decode": decode.mode, "split": split}
    if decode.mode == "valid":
        report.update(kept_argmax=kept["argmax"], kept_other=kept["other"],
                      kept_none=kept["none"], candidates=int(decode.candidates),
                      protocol=decode.protocol)
    return report


def write_predictions(datamodule, out: Path, decode_batch: Callable, description: str,
                      progress: bool = True, done: Collection[str] = frozenset(),
                      split: str = "test") -> tuple[int, int]:
    """One result file per model of ``split`` (:func:`write_prediction`).

    For each batch of ``datamodule.test_dataloader()`` (``split=test``) or
    ``datamodule.val_dataloader()`` (``split=validation``), set up: the rows ``keep`` of the
    models whose file name is not in ``done`` (a resume skips them), their ground truths as
    the store holds them, and ``decode_batch(batch, keep, gts)`` -> (the predicted vectors
    (len(keep), L, 17), the attributes of each file or None), without gradients; a progress
    bar of the batches named ``description``. Returns (files written, models skipped).
    """
    import torch

    written = skipped = 0
    loader = (datamodule.test_dataloader() if check_split(split) == "test"
              else datamodule.val_dataloader())
    with progress_bar(description, len(loader), enabled=progress) as update, torch.no_grad():
        for batch in loader:
            keep = [k for k, mid in enumerate(batch["id"])
                    if prediction_filename(mid) not in done]
            skipped += len(batch["id"]) - len(keep)
            if keep:
                mids = [batch["id"][k] for k in keep]
                # the ground truth as stored: the release vector, not a round trip through
                # the representation
                gts = [datamodule.store.get(mid) for mid in mids]
                preds, attrs = decode_batch(batch, keep, gts)
                for mid, pred, gt, a in zip(mids, preds, gts, attrs):
                    write_prediction(out, mid, pred, gt, a)
                    written += 1
            update(advance=1)
    return written, skipped


def _done(out: Path, decode: Decode) -> set[str]:
    """Names of the result files in ``out`` this decode wrote (a resume skips them)."""
    names = set()
    for path in out.glob("*.h5"):
        try:
            if decode.matches(read_prediction(path).attrs):
                names.add(path.name)
        except CADFormatError:
            pass                           # unreadable: written again
    return names


def _decode_valid(model, command, args, gts: list[np.ndarray], mids: list[str],
                  decode: Decode) -> tuple[np.ndarray, list[dict]]:
    """The validity-aware decode of one batch: (vectors (B, L, 17), attributes per model)."""
    import torch

    from deepcad_lit.cad import macro as M
    from deepcad_lit.lit.decoding import decode_candidates

    z = model.encode(command, args)
    gt_lens = [gt_length(g) for g in gts]
    length = model.net.max_len
    index = torch.arange(length)
    if decode.protocol == "release":          # the rows it scores: the ground truth's length
        rows = torch.stack([index < n for n in gt_lens])
    else:                                      # the prediction up to its own EOS
        first = model.decode_vectors(z)[..., 0].cpu() == M.EOS_IDX
        rows = (first.long().cumsum(1) - first.long()) == 0
    cands, counts = decode_candidates(model, z, int(decode.candidates), rows.to(z.device))
    cands, counts = cands.numpy(), counts.numpy()
    chosen, _ = first_valid(cands, counts, gt_lens, decode, mids)
    out = cands[np.arange(len(cands)), np.maximum(chosen, 0)]
    attrs = [{**decode.attrs(), "candidate": int(c)} for c in chosen]
    return out, attrs


def load_model(ckpt: str | os.PathLike, device: str = "cpu", task: str = "reconstruct"):
    """The autoencoder LightningModule of a checkpoint of task=train or of the release's
    ``ckpt_epoch*.pth`` (its network rebuilt from its config or its tensors), loaded with
    ``weights_only=True``. A CheckpointError (a UsageError) names a file that is missing or
    is not an autoencoder, and what it is."""
    from deepcad_lit.lit.frozen import load_autoencoder

    return load_autoencoder(ckpt, device, "ckpt", task)

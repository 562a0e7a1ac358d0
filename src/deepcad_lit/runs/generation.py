"""Models drawn from the latent GAN, decoded, built and written: what ``task=generate`` does
(its module doc says how, and what the folder holds), and what the main job,
``task=evaluate_gen`` and ``task=interpolate`` draw and write with.

:func:`load_generator` loads a GAN checkpoint and its autoencoder; :func:`generate` draws,
decodes, builds and writes (seeded and resumable; :func:`decode_batch`: one seeded batch);
:func:`write_generated` writes one vector file; :func:`check_truncation` and
:func:`check_protocol` read the options."""

from __future__ import annotations

import functools
import json
import os
import time
from collections import Counter
from pathlib import Path
from typing import Any

import numpy as np

from deepcad_lit.cad.artifacts import export_model
from deepcad_lit.cad.atomic import atomic_path, write_text
from deepcad_lit.cad.errors import CADFormatError, UsageError
from deepcad_lit.cad.sequence import GENERATION_PROTOCOLS
from deepcad_lit.cad.workers import failure_class, sample_clouds
from deepcad_lit.progress import progress_bar


STATUS_NAME, REPORT_NAME, GALLERY_NAME = "status.json", "report.json", "gallery.png"

VALID = "valid"

#: How reports and tables name the protocols of generation.
PROTOCOL_LABELS = {
    "release": "release protocol (sketch rows after the last extrusion dropped, as the "
               "release builds a decoded vector)",
    "strict": "strict (the decoded rows as they are: a sketch after the last extrusion is "
              "invalid)",
}


def check_truncation(value: Any, key: str = "truncation") -> float | None:
    """The bound of the GAN's noise (None: no truncation, the paper's N(0, 1)), or a
    UsageError naming ``key`` unless ``value`` is null or a number > 0."""
    from deepcad_lit.models.latent_gan import check_tau
    try:
        return check_tau(value)
    except ValueError:
        raise UsageError(f"{key}={value!r} is not a truncation of the GAN's noise: it must be "
                         f"a number > 0 (each noise coordinate drawn again while |n| > {key})",
                         f"{key}=null (the paper's N(0, 1) noise, the default) or a bound "
                         f"such as {key}=1.0") from None


def noise_label(truncation: float | None) -> str:
    """How reports name the noise a GAN sample was drawn from."""
    if truncation is None:
        return "N(0, 1) noise (the paper's)"
    return (f"N(0, 1) noise truncated to |n| <= {truncation:g} (each coordinate drawn again "
            f"while |n| > {truncation:g}; not the paper's protocol)")


def sampling_label(truncation: float | None, valid_only: bool) -> str:
    """The noise and whether invalid draws were resampled (``valid_only``)."""
    return noise_label(truncation) + ("; valid_only: invalid draws set aside and drawn "
                                      "again (resampling: the models kept are all valid by "
                                      "construction)" if valid_only else "; every draw kept")


def model_id(i: int) -> str:
    return f"{i:06d}"


def write_generated(path: str | os.PathLike, mid: str, vec: np.ndarray) -> Path:
    """One generated vector file: ``out_vec`` cut after its first EOS row, attribute id."""
    import h5py

    from deepcad_lit.cad.workers import canonical_vector
    vec = canonical_vector(vec)
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
        f.create_dataset("out_vec", data=vec)
        f.attrs["id"] = mid
    return Path(path)


def load_generator(ckpt: str | os.PathLike, ae_ckpt: str | os.PathLike | None = None,
                   device: str = "cpu", task: str = "generate"):
    """(the LatentGANModule, its frozen CADAutoencoder) of a GAN checkpoint: one of
    task=train_lgan (it names its autoencoder; ``ae_ckpt`` overrides where it is now) or the
    release's ``ckpt_epoch*.pth`` (it names none: ``ae_ckpt`` is then required). Any other
    file: a CheckpointError saying what it is."""
    from deepcad_lit.lit.checkpoint_kinds import GANS, CheckpointError, expect
    from deepcad_lit.lit.frozen import load_frozen_autoencoder
    from deepcad_lit.lit.latent_gan import LatentGANModule, release_gan_module

    found = expect(ckpt, GANS, "ckpt", task)
    if found.kind == "release_gan":
        if not ae_ckpt:
            raise CheckpointError(
                f"ckpt={found.path} is the DeepCAD release's latent GAN, which does not name "
                "the autoencoder whose latents it makes",
                "ae_ckpt=PATH (or ae=PATH) of that autoencoder: the release's "
                "ckpt_epoch1000.pth, or a checkpoint of task=train")
        gan = release_gan_module(found).to(device)
        sha256 = None
    else:
        gan = LatentGANModule.load_from_checkpoint(str(found.path), map_location=device,
                                                   weights_only=True)
        sha256 = gan.hparams.ae_sha256 or None       # where it is now must be the same file
    gan.eval().requires_grad_(False)
    ae = load_frozen_autoencoder(ae_ckpt or gan.hparams.ae_ckpt, sha256, device, task=task)
    if ae.net.config["d_z"] != gan.d_z:
        raise ValueError(f"{ckpt}: the GAN makes {gan.d_z}-d latents, the autoencoder "
                         f"decodes {ae.net.config['d_z']}-d ones")
    return gan, ae


def decode_batch(gan, ae, batch_index: int, batch: int, seed: int,
                 truncation: float | None = None) -> np.ndarray:
    """The vectors (batch, 60, 17) of noise batch ``batch_index`` (seeded ``[seed, b]``;
    ``truncation``: its bound, None for the plain N(0, 1))."""
    import torch
    g = torch.Generator().manual_seed(int(np.random.SeedSequence([seed, batch_index])
                                          .generate_state(1)[0]))
    z = gan.sample(batch, generator=g, truncation=truncation)
    return ae.decode_vectors(z).cpu().numpy()


def _read_status(out: Path) -> dict[str, str]:
    try:
        return dict(json.loads((out / STATUS_NAME).read_text()))
    except (OSError, ValueError):
        return {}


def check_protocol(protocol: str) -> str:
    """``protocol`` if it is one of generation's, else a UsageError with the fix."""
    if protocol not in GENERATION_PROTOCOLS:
        raise UsageError(f"protocol={protocol!r} is not a protocol of generation",
                         "protocol=release (the release's rules, the default) or "
                         "protocol=strict")
    return protocol


def _check_resume(out: Path, status: dict[str, str], protocol: str,
                  truncation: float | None = None) -> None:
    """A folder's models were built by one protocol (an earlier report says which; one
    written before there was a choice: strict) from one noise (its ``truncation``; one written
    before there was a choice: none); a rerun must use them."""
    if not status or not (out / REPORT_NAME).is_file():
        return
    try:
        report = json.loads((out / REPORT_NAME).read_text())
        before, tau = report.get("protocol", "strict"), report.get("truncation")
    except (OSError, ValueError, AttributeError):
        return
    if before != protocol:
        raise UsageError(f"{out} holds {len(status)} models built by the {before} protocol, "
                         f"this run asks for {protocol}",
                         f"protocol={before} to go on with them, or a new out=DIR")
    if tau != truncation:
        raise UsageError(f"{out} holds {len(status)} models drawn from {noise_label(tau)}, "
                         f"this run asks for {noise_label(truncation)}",
                         f"truncation={'null' if tau is None else f'{tau:g}'} to go on with "
                         "them, or a new out=DIR")


def _model_file(out: Path, mid: str) -> Path:
    """Where a generated model's vector file is: ``models/`` or, rejected, ``rejected/``."""
    path = out / "models" / f"{mid}.h5"
    return path if path.exists() else out / "rejected" / f"{mid}.h5"


def strict_statuses(out: Path, status: dict[str, str]) -> dict[str, str]:
    """The strict verdict of every model of ``status`` (verdicts by the release protocol):
    the same verdict where the strict reading holds the release's rows, else the decoder's
    reason (:func:`deepcad_lit.cad.sequence.strict_reason`; nothing is built again)."""
    from deepcad_lit.cad.artifacts import read_vector_file
    from deepcad_lit.cad.sequence import strict_reason

    strict = {}
    for mid, verdict in status.items():
        path = _model_file(out, mid)
        try:
            reason = strict_reason(read_vector_file(path), str(path))
        except CADFormatError:           # no vector to read: the same verdict either way
            reason = None
        strict[mid] = verdict if reason is None else reason
    return strict


def generate(gan, ae, out: str | os.PathLike, n: int, seed: int = 0, batch: int = 256,
             valid_only: bool = False, max_draw_factor: float = 4.0, workers: int | None = None,
             timeout: float | None = 30.0, step: bool = True, stl: bool = True,
             png: bool = True, size: int = 256, n_points: int = 2000, gallery_n: int = 64,
             chunk: int = 64, progress: bool = True, protocol: str = "release",
             truncation: float | None = None) -> dict[str, Any]:
    """Draw (the noise truncated to [-``truncation``, ``truncation``] where given), decode,
    build (by ``protocol``) and write; returns the report (also ``out/report.json``)."""
    out = Path(out)
    truncation = check_truncation(truncation)
    models, rejected = out / "models", out / "rejected"
    models.mkdir(parents=True, exist_ok=True)
    status = _read_status(out)
    _check_resume(out, status, check_protocol(protocol), truncation)
    job = functools.partial(export_model, step=step, stl=stl, png=png, size=size,
                            protocol=protocol)
    max_draws = int(np.ceil(n * max_draw_factor)) if valid_only else n
    t0 = time.perf_counter()
    decode_s = build_s = 0.0
    drawn = 0
    cache: dict[int, np.ndarray] = {}

    def vector(i: int) -> np.ndarray:
        b = i // batch
        if b not in cache:
            cache.clear()
            cache[b] = decode_batch(gan, ae, b, batch, seed, truncation)
        return cache[b][i % batch]

    with progress_bar("generate", n, enabled=progress, counters={"valid": 0}) as update:
        while True:
            n_valid = sum(v == VALID for v in status.values())
            goal_left = (n - n_valid) if valid_only else (n - len(status))
            if goal_left <= 0 or drawn >= max_draws:
                break
            # the next chunk of draws that have no status yet
            todo = []
            while len(todo) < min(chunk, max(goal_left, 1)) and drawn < max_draws:
                if model_id(drawn) not in status:
                    todo.append(drawn)
                drawn += 1
            if not todo:
                continue
            t1 = time.perf_counter()
            paths = {}
            for i in todo:
                mid = model_id(i)
                path = models / f"{mid}.h5"
                if not path.is_file():
                    write_generated(path, mid, vector(i))
                paths[mid] = str(path)
            decode_s += time.perf_counter() - t1
            t1 = time.perf_counter()
            results = sample_clouds(paths, n_points=n_points, seed=seed, workers=workers,
                                    timeout=timeout, job=job)
            build_s += time.perf_counter() - t1
            for mid, result in results.items():
                status[mid] = VALID if result.valid else (result.reason or "invalid")
                if valid_only and not result.valid:
                    rejected.mkdir(exist_ok=True)
                    for p in models.glob(f"{mid}.*"):
                        os.replace(p, rejected / p.name)
            write_text(out / STATUS_NAME, json.dumps(status, indent=0, sort_keys=True))
            n_valid = sum(v == VALID for v in status.values())
            update(completed=n_valid if valid_only else len(status), valid=n_valid)
    report = _report(out, status, n, seed, valid_only, max_draws, time.perf_counter() - t0,
                     decode_s, build_s, protocol, truncation)
    if gallery_n and png:
        shown = [mid for mid in sorted(status) if not valid_only or status[mid] == VALID]
        report["gallery"] = str(write_gallery(out, shown[:gallery_n], status,
                                              truncation=truncation, valid_only=valid_only))
    write_text(out / REPORT_NAME, json.dumps(report, indent=2))
    return report


def _counts(status: dict[str, str]) -> dict[str, Any]:
    """valid, invalid, valid_share, failures_by_class and failures of some verdicts."""
    failures = {mid: r for mid, r in sorted(status.items()) if r != VALID}
    n_valid = len(status) - len(failures)
    return {"valid": n_valid, "invalid": len(failures),
            "valid_share": n_valid / len(status) if status else None,
            "failures_by_class": dict(Counter(failure_class(r) for r in failures.values())
                                      .most_common()),
            "failures": failures}


def _report(out: Path, status: dict[str, str], n: int, seed: int, valid_only: bool,
            max_draws: int, seconds: float, decode_s: float, build_s: float,
            protocol: str = "release", truncation: float | None = None) -> dict[str, Any]:
    counts = _counts(status)
    report = {
        "out": str(out), "asked": n, "drawn": len(status), "protocol": protocol,
        "protocol_label": PROTOCOL_LABELS[protocol],
        "truncation": truncation, "noise": noise_label(truncation),
        "sampling": sampling_label(truncation, valid_only), **counts,
        "valid_only": valid_only, "max_draws": max_draws if valid_only else None,
        "cap_reached": bool(valid_only and counts["valid"] < n),
        "seed": seed, "seconds": seconds,
        "seconds_decode": decode_s, "seconds_build": build_s,
        "models_per_s": len(status) / seconds if seconds > 0 else None,
    }
    if protocol == "release":         # the strict count beside, labelled
        report["strict"] = {"protocol": "strict", "protocol_label": PROTOCOL_LABELS["strict"],
                            **_counts(strict_statuses(out, status))}
    return report


def write_gallery(out: Path, ids: list[str], status: dict[str, str], cols: int = 8,
                  truncation: float | None = None, valid_only: bool = False) -> Path:
    """``out/gallery.png``: each model's picture (or its failure reason) with its id; the
    title names a truncated noise and valid_only's resampling."""
    from deepcad_lit.cad.artifacts import picture
    from deepcad_lit.cad.render import gallery, save_png

    tiles, captions = [], []
    for mid in ids:
        folder = out / "models" if (out / "models" / f"{mid}.h5").exists() else out / "rejected"
        valid = status.get(mid) == VALID
        tiles.append(picture(folder / f"{mid}.h5", None if valid else status.get(mid)))
        captions.append(f"{mid} {'valid' if valid else 'invalid'}")
    title = (f"{len(ids)} generated models ({sum(status.get(i) == VALID for i in ids)} valid), "
             "each drawn to fit its tile"
             + (f"; noise truncated to |n| <= {truncation:g}" if truncation is not None else "")
             + ("; valid_only: invalid draws resampled" if valid_only else ""))
    return save_png(gallery(tiles, captions, cols=min(cols, max(len(tiles), 1)), title=title),
                    out / GALLERY_NAME)

"""The fit-checked decode of point cloud to CAD (``decode=fit``): candidates, each built and
checked against the input cloud, the best fit kept.

The encoder's z_hat is one guess; the input cloud is the evidence. From one input this module
makes a set of candidate vectors (:func:`propose`), in this order of sources
(:data:`SOURCES`, each an option of :class:`FitOptions`):

- ``rules``: the rules decode of z_hat (:func:`~deepcad_lit.lit.decoding.decode_rules`);
- ``argmax``: the paper's decode of z_hat;
- ``retrieval``: the vectors of the training models whose latents lie nearest to z_hat
  (:class:`~deepcad_lit.data.retrieval.RetrievalIndex`, built once beside the checkpoint);
- ``noise``: the rules decode of z_hat plus Gaussian noise at a few scales (clipped to the
  latent's range, [-1, 1]);
- ``nbest``: the next most probable vectors of the decoder around its argmax
  (:func:`~deepcad_lit.lit.decoding.decode_candidates`).

Equal vectors are made once; at most ``candidates`` are kept, in that order. Every candidate
is built and sampled in the fault-isolated workers of :mod:`deepcad_lit.cad.workers` (one
that hangs or crashes the kernel fails alone), placed in the input's frame exactly as
``task=pc2cad`` places its output (:mod:`deepcad_lit.cad.fit`), and scored by its Chamfer
distance to the input cloud (:func:`~deepcad_lit.metrics.functional.chamfer_distance`, both
in the input's box frame). The lowest is kept (:func:`fit_decode`); where no candidate builds
the rules decode is kept, with the reason. Only the input is read: never a ground truth.

``time_limit`` bounds the building per input; candidates are built in order (the first source
first, every input's first candidate before any input's second), so a limit that runs out
drops the last ones.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from ..cad.fit import JOBS
from ..cad.frame import BoxFrame
from ..data.retrieval import RetrievalIndex

log = logging.getLogger(__name__)

SOURCES = ("rules", "argmax", "retrieval", "noise", "nbest")
#: The decodes of point cloud to CAD: the fit check (ours), the rules decode (ours), the paper's.
PC2CAD_DECODES = ("fit", "rules", "argmax")


@dataclass
class FitOptions:
    """How many candidates of which source, and how they are built (module doc)."""

    sources: Sequence[str] = SOURCES
    candidates: int = 32             # at most this many distinct vectors per input
    retrieval: int = 16              # nearest training models (needs an index)
    noise_scales: Sequence[float] = (0.05, 0.1, 0.2)
    noise_draws: int = 4             # per scale
    nbest: int = 8                   # next most probable vectors after the argmax
    n_points: int = 1000             # points sampled on each candidate
    seed: int = 1                    # their draw (the evaluation's ground truth uses its own)
    time_limit: float | None = 12.0  # seconds of building per input (None: no limit)
    timeout: float | None = 10.0     # seconds per candidate
    workers: int | None = None       # processes (None: every core; 0: here, no isolation)
    protocol: str = "release"        # how a candidate's rows are read (task=pc2cad's)
    cache_dir: str | None = None     # keep candidate clouds between runs

    def __post_init__(self):
        bad = [s for s in self.sources if s not in SOURCES]
        if bad or not self.sources:
            raise ValueError(f"fit sources {list(self.sources)}: expected some of "
                             f"{', '.join(SOURCES)}")
        if int(self.candidates) < 1:
            raise ValueError(f"fit candidates={self.candidates}: at least 1")
        if self.protocol not in JOBS:
            raise ValueError(f"protocol={self.protocol!r}: expected one of {', '.join(JOBS)}")

    @classmethod
    def from_config(cls, cfg, **overrides) -> FitOptions:
        """From a config mapping (``task=pc2cad``'s ``fit:`` group); None values ignored."""
        values = {k: v for k, v in dict(cfg or {}).items() if v is not None}
        for key in ("sources", "noise_scales"):
            if key in values:
                values[key] = tuple(values[key])
        values.update(overrides)
        return cls(**values)


@dataclass
class FitChoice:
    """One input's outcome: the vector kept, where it came from and how well it fits."""

    vec: np.ndarray                  # (L, 17) int64, release vector
    source: str                      # "rules", "argmax", "retrieval 00001234", "noise 0.1", ...
    fit_cd: float | None             # CD to the input (box frame); None where none built
    made: int                        # distinct candidates made
    built: int                       # of them, built and sampled
    reason: str = ""                 # why none built (the first candidate's failure)
    fits: list[tuple[str, float | None]] = field(default_factory=list)  # every candidate's

    def attrs(self) -> dict:
        """The flat record an output file keeps of the choice."""
        return {"fit_cd": float("nan") if self.fit_cd is None else float(self.fit_cd),
                "fit_source": self.source, "fit_candidates": int(self.made),
                "fit_built": int(self.built)}


def _key(vec: np.ndarray) -> bytes:
    from ..data.results import cut_at_eos
    return np.ascontiguousarray(cut_at_eos(vec), dtype=np.int64).tobytes()


@torch.no_grad()
def propose(module, z: torch.Tensor, options: FitOptions,
            index: RetrievalIndex | None = None) -> list[list[tuple[np.ndarray, str]]]:
    """The candidates of each latent of ``z`` (B, d_z): per input a list of (release vector
    (60, 17) int64, source), distinct, at most ``options.candidates``, in the order of
    :data:`SOURCES` as ``options.sources`` names them (module doc). ``module``: a
    :class:`~deepcad_lit.lit.pc2cad.PointCloudEncoderModule`, or anything with its
    ``decode_vectors(z, decode)`` (``nbest`` needs its autoencoder, ``.ae``)."""
    b = len(z)
    per: list[list[list[tuple[np.ndarray, str]]]] = [[] for _ in range(b)]
    for source in options.sources:
        got: list[list[tuple[np.ndarray, str]]] = [[] for _ in range(b)]
        if source in ("rules", "argmax"):
            for i, v in enumerate(module.decode_vectors(z, source).cpu().numpy()):
                got[i].append((v, source))
        elif source == "retrieval":
            if index is None or not options.retrieval:
                continue
            near, _ = index.nearest(z.float().cpu().numpy(), options.retrieval)
            for i, row in enumerate(near):
                got[i] += [(index.vector(j), f"retrieval {index.ids[j]}") for j in row]
        elif source == "noise":
            scales = [float(s) for s in options.noise_scales]
            draws = int(options.noise_draws)
            if not scales or draws < 1:
                continue
            g = torch.Generator(device="cpu").manual_seed(int(options.seed))
            eps = torch.randn(len(scales), draws, *z.shape, generator=g).to(z)
            s = torch.tensor(scales, dtype=z.dtype, device=z.device).view(-1, 1, 1, 1)
            noisy = (z.unsqueeze(0).unsqueeze(0) + s * eps).clamp(-1, 1)
            vecs = module.decode_vectors(noisy.reshape(-1, z.shape[-1]), "rules").cpu().numpy()
            vecs = vecs.reshape(len(scales), draws, b, *vecs.shape[1:])
            for i in range(b):
                got[i] += [(vecs[si, d, i], f"noise {scales[si]:g}")
                           for si in range(len(scales)) for d in range(draws)]
        elif source == "nbest":
            if options.nbest < 1 or getattr(module, "ae", None) is None:
                continue
            from .decoding import decode_candidates
            vecs, count = decode_candidates(module.ae, z, int(options.nbest) + 1)
            for i in range(b):
                got[i] += [(vecs[i, j].numpy(), "nbest") for j in range(1, int(count[i]))]
        for i in range(b):
            per[i].append(got[i])
    out = []
    for i in range(b):
        seen, kept = set(), []
        for group in per[i]:
            for vec, source in group:
                key = _key(vec)
                if key not in seen and len(kept) < options.candidates:
                    seen.add(key)
                    kept.append((np.asarray(vec, np.int64), source))
        out.append(kept)
    return out


def fit_decode(module, clouds: np.ndarray | torch.Tensor, options: FitOptions,
               index: RetrievalIndex | None = None, z: torch.Tensor | None = None,
               progress: bool = False) -> list[FitChoice]:
    """The fit-checked decode of each input cloud (B, N, >= 3) (module doc): its z (the
    encoder's, unless ``z`` is given), its candidates, each built and scored against the cloud;
    the best fit of each."""
    from ..cad.workers import default_workers, sample_clouds
    from ..metrics.functional import chamfer_distance

    clouds_t = torch.as_tensor(np.asarray(clouds), dtype=torch.float32)
    if z is None:
        device = next(module.parameters()).device
        z = module(clouds_t.to(device))
    candidates = propose(module, z, options, index)
    # every input's first candidate before any input's second: a time limit drops the last
    order = [(i, r) for r in range(max(map(len, candidates), default=0))
             for i in range(len(candidates)) if r < len(candidates[i])]
    limit = None if options.time_limit is None else float(options.time_limit) * len(candidates)
    results = sample_clouds([candidates[i][r][0] for i, r in order], options.n_points,
                            options.seed, workers=(default_workers() if options.workers is None
                                                   else int(options.workers)),
                            timeout=options.timeout, cache_dir=options.cache_dir,
                            progress=progress, job=JOBS[options.protocol],
                            description="fit check: candidates", time_limit=limit)
    by_input: dict[int, list] = {i: [None] * len(c) for i, c in enumerate(candidates)}
    for (i, r), res in zip(order, results):
        by_input[i][r] = res
    # the inputs in their own box frame (task=pc2cad's frame of a scan, whatever came in)
    targets = [torch.as_tensor(BoxFrame.fit(c[:, :3].numpy()).to_frame(c[:, :3].numpy()),
                               dtype=torch.float32) for c in clouds_t]
    pairs = [(i, r) for i, rs in by_input.items() for r, res in enumerate(rs) if res.valid]
    cd = {}
    if pairs:
        a = torch.stack([targets[i] for i, _ in pairs])
        p = torch.stack([torch.as_tensor(by_input[i][r].points) for i, r in pairs])
        cd = dict(zip(pairs, chamfer_distance(a, p).tolist()))
    choices = []
    for i, cands in enumerate(candidates):
        fits = [(source, cd.get((i, r))) for r, (_, source) in enumerate(cands)]
        built = [(value, r) for r, (_, value) in enumerate(fits) if value is not None]
        if built:
            value, r = min(built)
            choices.append(FitChoice(cands[r][0], cands[r][1], float(value), len(cands),
                                     len(built), fits=fits))
        else:
            first = by_input[i][0] if cands else None
            reason = (first.reason if first is not None else "no candidates") or "failed"
            fallback = cands[0] if cands else (module.decode_vectors(
                z[i:i + 1], "rules")[0].cpu().numpy(), "rules")
            choices.append(FitChoice(np.asarray(fallback[0], np.int64), fallback[1], None,
                                     len(cands), 0, reason, fits))
    return choices


def build_index(ae, dataloader, ae_sha256: str, split: str = "train",
                progress: bool = False) -> RetrievalIndex:
    """The :class:`RetrievalIndex` of a split: the frozen autoencoder's z of every model of
    ``dataloader`` (batches with ``id``, ``command``, ``args``, ``vec``), their vectors;
    ``ae_sha256`` names the autoencoder (its checkpoint's hash)."""
    from ..progress import progress_bar

    ids, zs, vecs = [], [], []
    device = next(ae.parameters()).device
    with torch.no_grad(), progress_bar(f"retrieval index ({split})", len(dataloader),
                                       enabled=progress) as update:
        for batch in dataloader:
            ids += list(batch["id"])
            zs.append(ae.encode(batch["command"].to(device), batch["args"].to(device)).cpu())
            vecs += list(batch["vec"].cpu().numpy())
            update(advance=1)
    z = torch.cat(zs).numpy() if zs else np.zeros((0, int(ae.net.config["d_z"])), np.float32)
    return RetrievalIndex.of(ids, z, vecs, ae_sha256, split)


def load_index(path, ae_sha256: str) -> RetrievalIndex | None:
    """The index at ``path`` if it exists and belongs to the autoencoder ``ae_sha256``; None
    (with a warning saying why, and that retrieval is left out) otherwise."""
    from pathlib import Path

    from ..data.retrieval import read_index

    if not Path(path).exists():
        log.warning("no retrieval index at %s: the fit check goes on without retrieval "
                    "candidates (task=train_pc2cad writes one; task=evaluate_pc2cad makes it "
                    "from the data)", path)
        return None
    index = read_index(path)
    if index.ae_sha256 != ae_sha256:
        log.warning("the retrieval index %s belongs to another autoencoder (sha256 %s..., not "
                    "%s...): left out", path, index.ae_sha256[:12], ae_sha256[:12])
        return None
    return index


__all__ = ["FitOptions", "FitChoice", "propose", "fit_decode", "build_index", "load_index",
           "SOURCES", "PC2CAD_DECODES"]

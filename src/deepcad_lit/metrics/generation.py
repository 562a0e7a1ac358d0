"""Shape generation metrics (format.md section 5; the supplement's "Metrics"): coverage
(COV), minimum matching distance (MMD) and Jensen-Shannon divergence (JSD) between a set of
generated clouds and a set of reference clouds.

All take ``update(generated, reference)`` with (B, N, 3) and (B', M, 3) float clouds (either
B may be 0; every generated cloud has the same N, every reference cloud the same M) and
compute over everything accumulated.

``normalize=True`` (the default, the release's protocol) scales each cloud, in ``update``,
by 1 / max |coordinate| with no centring (:func:`~deepcad_lit.metrics.functional.
normalize_clouds`) before anything is computed; pass ``normalize=False`` for clouds already
prepared. (The autoencoder's :class:`~deepcad_lit.metrics.ChamferDistance` never scales.)
``chunk`` and ``backend`` are passed to :func:`~deepcad_lit.metrics.functional.
pairwise_chamfer`.

COV and MMD come from one (G, S) pairwise Chamfer matrix: :class:`GenerationMetrics`
computes it once for both (and JSD), where separate :class:`Coverage` and
:class:`MinimumMatchingDistance` objects would compute it twice. Use ``update`` and
``compute``; ``forward`` would compute the matrix of every batch. Under DDP every process
gathers both sets and computes the whole matrix.
"""

from __future__ import annotations

from typing import Any

import torch
from torch import Tensor
from torchmetrics import Metric
from torchmetrics.utilities import dim_zero_cat

from . import functional as F


class _CloudSets(Metric):
    """Holds the two sets. Clouds are stored flat (1-D, ``dist_reduce_fx="cat"``) with their
    point counts (``max``-reduced), so that a process that saw no cloud of a set still
    synchronises (torchmetrics gives it an empty 1-D tensor)."""

    is_differentiable = False
    full_state_update = False

    def __init__(self, normalize: bool = True, chunk: int = 64, backend: str = "auto",
                 **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if backend not in F.BACKENDS:
            raise ValueError(f"backend must be one of {F.BACKENDS}, got {backend!r}")
        self.normalize = bool(normalize)
        self.chunk = int(chunk)
        self.backend = backend
        for name in ("generated", "reference"):
            self.add_state(name, default=[], dist_reduce_fx="cat")
            self.add_state(f"{name}_points", default=torch.tensor(0, dtype=torch.int64),
                           dist_reduce_fx="max")

    def update(self, generated: Tensor, reference: Tensor) -> None:
        """generated (B, N, 3), reference (B', M, 3) float point clouds."""
        for name, clouds in (("generated", generated), ("reference", reference)):
            clouds = F._as_clouds(clouds, name)
            if clouds.shape[0] == 0:
                continue
            if clouds.shape[1] == 0:
                raise ValueError(f"{name}: clouds without points, shape {tuple(clouds.shape)}")
            seen = getattr(self, f"{name}_points")
            if int(seen) not in (0, clouds.shape[1]):
                raise ValueError(f"{name}: clouds of {clouds.shape[1]} points after clouds of "
                                 f"{int(seen)}; every cloud of a set needs the same count")
            if self.normalize:
                clouds = F.normalize_clouds(clouds)
            getattr(self, name).append(clouds.to(self.dtype).flatten())
            seen.fill_(clouds.shape[1])


def _stored(metric: _CloudSets, name: str) -> Tensor:
    flat, points = getattr(metric, name), int(getattr(metric, f"{name}_points"))
    flat = dim_zero_cat(flat) if len(flat) else torch.zeros(0, dtype=metric.dtype,
                                                            device=metric.device)
    return flat.reshape(-1, max(points, 1), 3)


class Coverage(_CloudSets):
    """COV: the share of reference clouds that are the nearest reference (Chamfer distance;
    the first one on ties) of at least one generated cloud. Scalar float64 fraction in
    [0, 1] (tables: x 100); nan if either set is empty.

    >>> gen = torch.tensor([[[0., 0, 0]], [[0.1, 0, 0]]])
    >>> ref = torch.tensor([[[0., 0, 0]], [[1., 0, 0]]])
    >>> metric = Coverage(normalize=False); metric.update(gen, ref); metric.compute()
    tensor(0.5000, dtype=torch.float64)
    """

    higher_is_better = True

    def compute(self) -> Tensor:
        return F.coverage_and_mmd(_stored(self, "generated"), _stored(self, "reference"),
                                  normalize=False, chunk=self.chunk,
                                  backend=self.backend)[0]


class MinimumMatchingDistance(_CloudSets):
    """MMD: the mean over reference clouds of the Chamfer distance to the nearest generated
    cloud. Scalar float64, unscaled (tables: x 10^2); nan if either set is empty.

    >>> gen = torch.tensor([[[0., 0, 0]], [[0.1, 0, 0]]])
    >>> ref = torch.tensor([[[0., 0, 0]], [[1., 0, 0]]])
    >>> metric = MinimumMatchingDistance(normalize=False); metric.update(gen, ref)
    >>> metric.compute()
    tensor(0.8100, dtype=torch.float64)
    """

    higher_is_better = False

    def compute(self) -> Tensor:
        return F.coverage_and_mmd(_stored(self, "generated"), _stored(self, "reference"),
                                  normalize=False, chunk=self.chunk,
                                  backend=self.backend)[1]


class GenerationMetrics(_CloudSets):
    """COV, MMD and JSD together, from one pairwise Chamfer matrix:
    ``{"cov", "mmd", "jsd"}``, scalar float64 tensors, unscaled (see :class:`Coverage`,
    :class:`MinimumMatchingDistance`, :class:`JensenShannonDivergence`).

    >>> gen = torch.tensor([[[0., 0, 0]], [[0.1, 0, 0]]])
    >>> ref = torch.tensor([[[0., 0, 0]], [[1., 0, 0]]])
    >>> metric = GenerationMetrics(normalize=False); metric.update(gen, ref)
    >>> {k: round(float(v), 4) for k, v in metric.compute().items()}
    {'cov': 0.5, 'mmd': 0.81, 'jsd': 0.5}
    """

    higher_is_better = None

    def __init__(self, normalize: bool = True, chunk: int = 64, backend: str = "auto",
                 resolution: int = F.JSD_RESOLUTION, **kwargs: Any) -> None:
        super().__init__(normalize=normalize, chunk=chunk, backend=backend, **kwargs)
        self.resolution = int(resolution)

    def compute(self) -> dict[str, Tensor]:
        generated, reference = _stored(self, "generated"), _stored(self, "reference")
        cov, mmd = F.coverage_and_mmd(generated, reference, normalize=False, chunk=self.chunk,
                                  backend=self.backend)
        jsd = F.jensen_shannon_divergence(generated, reference, normalize=False,
                                          resolution=self.resolution)
        return {"cov": cov, "mmd": mmd, "jsd": jsd}


class JensenShannonDivergence(Metric):
    """JSD (base 2) between the point distributions of the generated and the reference set
    over the release's grid: ``resolution`` nodes per axis at linspace(-1, 1, resolution)
    (28^3 by default), each point counted at its nearest node
    (:func:`~deepcad_lit.metrics.functional.point_occupancy`).
    Scalar float64 in [0, 1], unscaled (tables: x 10^2); nan if either set is empty.

    Only the two histograms are kept (``sum``-reduced), so memory does not grow with the sets.

    >>> a = torch.tensor([[[-0.5, -0.5, -0.5]]]); b = torch.tensor([[[0.5, 0.5, 0.5]]])
    >>> metric = JensenShannonDivergence(normalize=False); metric.update(a, b)
    >>> metric.compute()
    tensor(1., dtype=torch.float64)
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, normalize: bool = True, resolution: int = F.JSD_RESOLUTION,
                 **kwargs: Any) -> None:
        super().__init__(**kwargs)
        if resolution < 2:
            raise ValueError(f"resolution must be at least 2, got {resolution}")
        self.normalize = bool(normalize)
        self.resolution = int(resolution)
        for name in ("generated_counts", "reference_counts"):
            self.add_state(name, default=torch.zeros(self.resolution ** 3, dtype=torch.int64),
                           dist_reduce_fx="sum")

    def update(self, generated: Tensor, reference: Tensor) -> None:
        """generated (B, N, 3), reference (B', M, 3) float point clouds."""
        for name, clouds in (("generated", generated), ("reference", reference)):
            clouds = F._as_clouds(clouds, name)
            if self.normalize:
                clouds = F.normalize_clouds(clouds)
            counts = getattr(self, f"{name}_counts")
            counts += F.point_occupancy(clouds, self.resolution).to(counts.device)

    def compute(self) -> Tensor:
        return F.jensen_shannon_divergence_from_counts(self.generated_counts,
                                                       self.reference_counts)

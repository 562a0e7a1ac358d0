"""PointNet++ (Qi et al. 2017), single-scale grouping, in plain torch: the point-cloud encoder
of DeepCAD's point cloud to CAD (the supplement).

Set abstraction levels at 512 / 256 / 128 centres with ball radii 0.1 / 0.2 / 0.4 (units of
a frame whose largest half-extent is 0.75: the box frame of :mod:`deepcad_lit.cad.frame`, or
the DeepCAD normalised frame), then a global level (a shared MLP on every remaining centre,
max-pooled), then an MLP to the autoencoder's latent size with tanh (the autoencoder's z is
tanh-bounded too). Every operation is batched and device-agnostic (CPU and CUDA alike; no
custom kernels).

The sampling and grouping, exactly:

- :func:`farthest_point_sample`: the first index is ``start``; each next one is the point
  whose distance to the chosen set (its nearest chosen point) is largest, the lowest index on
  ties. Squared Euclidean distances, in the input's dtype.
- :func:`ball_query`: for each centre, the first ``k`` points (in index order) whose squared
  distance to it is below ``radius**2`` (strictly); where fewer than ``k`` are found the rest
  of the slots repeat the first one found (the classic CUDA kernel's padding). A centre with
  no point in its ball (impossible for centres drawn from the cloud itself, which lie at
  distance 0) gets its nearest point in every slot. The test is made as
  ``|p|^2 - 2 c.p < r^2 - |c|^2`` (a matrix product): the same as the difference form but
  for a point within rounding (~1e-7 relative in float32) of the sphere.
- grouping: the neighbours' coordinates relative to their centre, divided by the radius (so
  every level's MLP sees inputs of order 1), concatenated with their features.

Shapes: points (B, N, 3), features (B, N, C) or None; the encoder takes (B, N, 3 + C_in).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
from torch import nn

# Elements of the largest (chunk, S, N) distance block the ball query makes at once: bounds
# its memory (~16 MiB of float32) whatever the batch.
BALL_QUERY_BLOCK = 1 << 22


def farthest_point_sample(points: torch.Tensor, n: int, start: int = 0) -> torch.Tensor:
    """(B, N, 3) -> (B, n) int64 indices of farthest point sampling (module doc).

    >>> pts = torch.tensor([[[0., 0, 0], [1, 0, 0], [3, 0, 0], [2, 0, 0]]])
    >>> farthest_point_sample(pts, 3).tolist()
    [[0, 2, 1]]
    """
    if points.dim() != 3 or points.shape[-1] != 3:
        raise ValueError(f"points of shape {tuple(points.shape)}, expected (B, N, 3)")
    b, n_points, _ = points.shape
    if not 0 < n <= n_points:
        raise ValueError(f"cannot sample {n} of {n_points} points")
    if not 0 <= start < n_points:
        raise ValueError(f"start={start} outside 0..{n_points - 1}")
    out = torch.empty((b, n), dtype=torch.long, device=points.device)
    rows = torch.arange(b, device=points.device)
    nearest = torch.full((b, n_points), float("inf"), dtype=points.dtype, device=points.device)
    current = torch.full((b,), start, dtype=torch.long, device=points.device)
    # one contiguous (B, N) array per coordinate: a reduction over a last dimension of 3 is
    # slow, and (dx^2 + dy^2) + dz^2 is also the order numpy sums a row of 3
    px, py, pz = (c.contiguous() for c in points.unbind(-1))
    for i in range(n):
        out[:, i] = current
        centre = points[rows, current]                                   # (B, 3)
        d = (px - centre[:, 0:1]).square_()
        d += (py - centre[:, 1:2]).square_()
        d += (pz - centre[:, 2:3]).square_()
        torch.minimum(nearest, d, out=nearest)
        current = nearest.argmax(-1)          # the first maximum: the lowest index on ties
    return out


def gather_points(values: torch.Tensor, index: torch.Tensor) -> torch.Tensor:
    """values (B, N, C), index (B, ...) int -> (B, ..., C): ``values[b, index[b, ...]]``."""
    b = values.shape[0]
    flat = index.reshape(b, -1)
    out = torch.gather(values, 1, flat.unsqueeze(-1).expand(-1, -1, values.shape[-1]))
    return out.reshape(*index.shape, values.shape[-1])


@torch.no_grad()
def ball_query(points: torch.Tensor, centres: torch.Tensor, radius: float, k: int
               ) -> torch.Tensor:
    """points (B, N, 3), centres (B, S, 3) -> (B, S, k) int64 neighbour indices (module doc).

    Computed in blocks of the batch so that no more than :data:`BALL_QUERY_BLOCK` distances
    are held at once.
    """
    if points.dim() != 3 or centres.dim() != 3 or points.shape[0] != centres.shape[0]:
        raise ValueError(f"points {tuple(points.shape)} and centres {tuple(centres.shape)}: "
                         "expected (B, N, 3) and (B, S, 3)")
    b, n, _ = points.shape
    s = centres.shape[1]
    k_eff = min(k, n)
    out = torch.empty((b, s, k), dtype=torch.long, device=points.device)
    step = max(1, BALL_QUERY_BLOCK // max(1, s * n))
    order = torch.arange(n, dtype=torch.int32, device=points.device)
    r2 = float(radius) ** 2
    p_sq = points.square().sum(-1)                                       # (B, N)
    c_sq = centres.square().sum(-1)                                      # (B, S)
    for lo in range(0, b, step):
        p, c = points[lo:lo + step], centres[lo:lo + step]
        # |p - c|^2 < r^2  <=>  |p|^2 - 2 c.p < r^2 - |c|^2: one fused matrix product
        lhs = torch.baddbmm(p_sq[lo:lo + step].unsqueeze(1), c, p.transpose(1, 2), alpha=-2)
        inside = lhs < (r2 - c_sq[lo:lo + step]).unsqueeze(-1)          # (b', S, N)
        # index order among the points inside; n (past every index) for those outside
        ranked = torch.where(inside, order, n)
        first = ranked.topk(k_eff, dim=-1, largest=False, sorted=True).values
        head = first[..., :1]
        empty = head == n
        if bool(empty.any()):                # no point in the ball: its nearest point
            d = ((c.unsqueeze(2) - p.unsqueeze(1)) ** 2).sum(-1)
            head = torch.where(empty, d.argmin(-1, keepdim=True).to(head.dtype), head)
        first = torch.where(first < n, first, head)
        if k_eff < k:                        # fewer points than k: pad with the first one
            first = torch.cat([first, head.expand(-1, -1, k - k_eff)], dim=-1)
        out[lo:lo + step] = first.long()
    return out


class SharedMLP(nn.Sequential):
    """Linear + BatchNorm + ReLU per layer, applied to the last dimension of (..., C)
    (a 1x1 convolution, channels last)."""

    def __init__(self, channels: Sequence[int]):
        layers: list[nn.Module] = []
        for c_in, c_out in zip(channels[:-1], channels[1:]):
            layers += [nn.Linear(c_in, c_out, bias=False), _ChannelsLastBatchNorm(c_out),
                       nn.ReLU(inplace=True)]
        super().__init__(*layers)


class _ChannelsLastBatchNorm(nn.BatchNorm1d):
    """BatchNorm1d over the last dimension of (..., C)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape
        return super().forward(x.reshape(-1, shape[-1])).reshape(shape)


class SetAbstraction(nn.Module):
    """One level: FPS to ``n_centres``, ball query (``radius``, ``k``), group, shared MLP,
    max over each ball. ``n_centres=None``: the global level (one group of every point,
    coordinates as they are)."""

    def __init__(self, n_centres: int | None, radius: float | None, k: int | None,
                 channels: Sequence[int]):
        super().__init__()
        self.n_centres, self.radius, self.k = n_centres, radius, k
        self.mlp = SharedMLP(channels)

    def forward(self, xyz: torch.Tensor, features: torch.Tensor | None
                ) -> tuple[torch.Tensor | None, torch.Tensor]:
        """xyz (B, N, 3), features (B, N, C) or None -> centres (B, S, 3) (None for the global
        level), features (B, S, C') ((B, C') for the global level)."""
        if self.n_centres is None:
            grouped = xyz if features is None else torch.cat([xyz, features], dim=-1)
            return None, self.mlp(grouped).amax(dim=1)
        with torch.no_grad():
            centre_idx = farthest_point_sample(xyz.detach(), self.n_centres)
        centres = gather_points(xyz, centre_idx)                          # (B, S, 3)
        neighbours = ball_query(xyz.detach(), centres.detach(), self.radius, self.k)
        local = (gather_points(xyz, neighbours) - centres.unsqueeze(2)) / self.radius
        if features is not None:
            local = torch.cat([local, gather_points(features, neighbours)], dim=-1)
        return centres, self.mlp(local).amax(dim=2)                       # (B, S, C')


class PointNet2Encoder(nn.Module):
    """A point cloud (B, N, 3 + in_features) -> a latent vector (B, out_dim) in (-1, 1).

    Args:
        out_dim: the latent size (the autoencoder's d_z).
        in_features: per-point features after the xyz columns (0: xyz only; 3: normals).
        centres, radii, k: the set abstraction levels (before the global one).
        mlps: each level's shared MLP widths, the global level's last (len(centres) + 1
            lists); a level's input width is added in front (3 + the previous width).
        head: the widths of the final MLP before the out_dim layer (Linear + BatchNorm +
            ReLU each, dropout ``dropout`` after each), then Linear(out_dim) + tanh.
    """

    def __init__(self, out_dim: int = 256, in_features: int = 0,
                 centres: Sequence[int] = (512, 256, 128),
                 radii: Sequence[float] = (0.1, 0.2, 0.4), k: Sequence[int] | int = 32,
                 mlps: Sequence[Sequence[int]] = ((32, 32, 64), (64, 64, 128), (128, 128, 256),
                                                  (256, 512, 1024)),
                 head: Sequence[int] = (512, 256), dropout: float = 0.0):
        super().__init__()
        centres, radii = [int(c) for c in centres], [float(r) for r in radii]
        ks = [int(k)] * len(centres) if isinstance(k, int) else [int(x) for x in k]
        mlps = [[int(c) for c in m] for m in mlps]
        if not (len(centres) == len(radii) == len(ks) == len(mlps) - 1):
            raise ValueError(f"{len(centres)} centres, {len(radii)} radii, {len(ks)} k and "
                             f"{len(mlps)} MLPs: expected one of each per level and one MLP "
                             "more for the global level")
        self.config = {"out_dim": int(out_dim), "in_features": int(in_features),
                       "centres": centres, "radii": radii, "k": ks, "mlps": mlps,
                       "head": [int(h) for h in head], "dropout": float(dropout)}
        self.out_dim, self.in_features = int(out_dim), int(in_features)
        levels, width = [], int(in_features)
        for i, channels in enumerate(mlps):
            glob = i == len(centres)
            levels.append(SetAbstraction(None if glob else centres[i], None if glob else radii[i],
                                         None if glob else ks[i], [3 + width, *channels]))
            width = channels[-1]
        self.levels = nn.ModuleList(levels)
        layers: list[nn.Module] = []
        for h in head:
            layers += [nn.Linear(width, h, bias=False), nn.BatchNorm1d(h), nn.ReLU(inplace=True)]
            if dropout:
                layers.append(nn.Dropout(dropout))
            width = h
        layers += [nn.Linear(width, self.out_dim), nn.Tanh()]
        self.head = nn.Sequential(*layers)

    def forward(self, cloud: torch.Tensor) -> torch.Tensor:
        """(B, N, 3 + in_features) -> (B, out_dim)."""
        if cloud.dim() != 3 or cloud.shape[-1] != 3 + self.in_features:
            raise ValueError(f"cloud of shape {tuple(cloud.shape)}, expected "
                             f"(B, N, {3 + self.in_features})")
        xyz = cloud[..., :3].contiguous()
        features = cloud[..., 3:].contiguous() if self.in_features else None
        for level in self.levels:
            xyz, features = level(xyz, features)
        return self.head(features)


__all__ = ["PointNet2Encoder", "SetAbstraction", "SharedMLP", "farthest_point_sample",
           "ball_query", "gather_points", "BALL_QUERY_BLOCK"]

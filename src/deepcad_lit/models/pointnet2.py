"""PointNet++ (Qi et al. 2017), single-scale grouping, in plain torch: the point-cloud encoder
of DeepCAD's point cloud to CAD (the supplement).

Set abstraction levels at 512 / 256 / 128 centres with ball radii 0.1 / 0.2 / 0.4 (units of
a frame whose largest half-extent is 0.75: the box frame of :mod:`deepcad_lit.cad.frame`, or
the DeepCAD normalised frame), then a global level (a shared MLP on every remaining centre,
max-pooled), then an MLP to the autoencoder's latent size with tanh (the autoencoder's z is
tanh-bounded too). Every operation is batched; on a GPU all of it is torch.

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

How it runs (the results above do not depend on it):

- On CPU, float32 or float64, the sampling and the ball query's selection are loops compiled
  by numba (:mod:`._numba_pointnet2`; a dependency already, so no C compiler is needed):
  farthest point sampling with the torch loop's arithmetic, operation for operation, so the
  same indices, ties included; the ball query from the same matrix product's test values as
  the torch version, stopping at the k-th point found instead of ranking the whole row
  (``topk``), so the same neighbours. Compiled on first use (~5 s) and cached on disk by
  numba; checked against the torch loops on a cloud with ties when loaded; the batch is
  split over torch's threads. Where numba cannot be imported or compile, or fails that
  check, and with ``DEEPCAD_LIT_NATIVE=0`` in the environment (which also forces the
  Chamfer distances' torch path), the torch loops run (:data:`native_unavailable_reason`
  says why). In the recipe's training step (batch 32, three levels, one thread of a 2-core
  AMD EPYC): the sampling 166 -> 22 ms a step, the ball query 225 -> 75 ms (most of what
  is left is the matrix product), benchmarks/results/pc2cad/encoder_step_speed.json.
- Each level's first Linear is applied to the points before they are grouped:
  ``W [(p - c) / r, f] = W_p p / r + W_f f - W_p c / r`` is computed for the N points and
  the S centres and then gathered, instead of for the S x k grouped rows (8x fewer rows at
  the recipe's levels). The same function; float32 rounding differs (the loss to ~1e-6;
  the gradients as much as a change of the thread count moves them; in float64 to 1e-12).
- Each ReLU runs in place on its BatchNorm's (rows, C) output; on a view of it autograd would
  copy the whole gradient back in the backward pass.
- Not on by default (``Paths(max_pool_first=True)``): each max over a ball (and the global
  one) by ``max``, whose gradient goes to the first maximal element, not ``amax``, whose
  gradient is split evenly among equal maxima through a mask, its count and a division over
  the whole grouped tensor. Its backward pass is cheaper and its forward dearer: no faster a
  step on the 2-core AMD EPYC (``benchmarks/pc2cad.py --levers``). The values are the same.
  Where they tie, the tied elements are copies of one row (the ball query's padding repeats
  a neighbour; a cloud topped up by repeated points has equal rows): equal rows have equal
  derivatives all the way back, so however a gradient is split among them the parameters'
  gradients (and the gradient the gather sums into a point) are the same. Two different
  rows tied at one value is the one case where the two differ.
- :func:`torch_loops` (a context manager) gives the direct form of everything -- the torch
  loops, the grouped rows through the whole MLP -- in this thread: the code path before
  these, which ``benchmarks/pc2cad.py`` times beside the one above and the tests compare.

Shapes: points (B, N, 3), features (B, N, C) or None; the encoder takes (B, N, 3 + C_in).
"""

from __future__ import annotations

import importlib
import threading
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from types import ModuleType

import torch
from torch import nn

from deepcad_lit.native import NATIVE_ENV, NativeKernel, import_kernel

# Elements of the largest (chunk, S, N) distance block the ball query makes at once: bounds
# its memory (~16 MiB of float32) whatever the batch.
BALL_QUERY_BLOCK = 1 << 22

_paths = threading.local()


def _build_kernel() -> ModuleType:
    """The compiled loops, imported (compiled or loaded from numba's disk cache) and checked
    against the torch loops."""
    kernel = import_kernel(lambda: importlib.import_module(f"{__package__}._numba_pointnet2"))
    _self_check(kernel)
    return kernel


_KERNEL = NativeKernel(_build_kernel)
#: Why the compiled loops are not in use (None while they are, or before the first try).
native_unavailable_reason: str | None = None


def native_kernel() -> ModuleType | None:
    """The compiled sampling and grouping loops (:mod:`._numba_pointnet2`), compiled or
    loaded from numba's disk cache on first use and checked against the torch loops on a
    small cloud with ties; None where numba cannot be imported, compile or pass the check,
    or where ``DEEPCAD_LIT_NATIVE=0`` (:data:`native_unavailable_reason` says which)."""
    global native_unavailable_reason
    kernel = _KERNEL.get()
    native_unavailable_reason = _KERNEL.reason
    return kernel


def _self_check(kernel: ModuleType) -> None:
    """The compiled loops against the torch ones on a grid (ties everywhere) plus a few
    random points, in float32 and float64: equal, or a RuntimeError."""
    grid = torch.stack(torch.meshgrid(*[torch.arange(4.0)] * 3, indexing="ij"), -1)
    cloud = torch.cat([grid.reshape(1, -1, 3) / 4,
                       torch.rand(1, 36, 3, generator=torch.Generator().manual_seed(0))], 1)
    for dtype in (torch.float32, torch.float64):
        pts = cloud.to(dtype).expand(2, -1, -1).contiguous()
        idx = _fps_torch(pts, 40, 3)
        if not torch.equal(_fps_native(kernel, pts, 40, 3), idx):
            raise RuntimeError(f"self-check failed: farthest point sampling ({dtype})")
        centres = torch.cat([gather_points(pts, idx), torch.full((2, 1, 3), 9.0, dtype=dtype)],
                            1)                                  # the last ball is empty
        for radius, k in ((0.3, 8), (0.6, 120)):
            if not torch.equal(_ball_query_native(kernel, pts, centres, radius, k),
                               _ball_query_torch(pts, centres, radius, k)):
                raise RuntimeError(f"self-check failed: ball query ({dtype}, r {radius})")


@dataclass(frozen=True)
class Paths:
    """How the encoder runs (module doc), each part on (the default) or in its direct form:
    ``native_fps`` / ``native_ball``: the compiled sampling / ball query where they apply;
    ``relu_on_rows``: each ReLU in place on its BatchNorm's (rows, C) output;
    ``first_layer_before_grouping``: each level's first Linear on the points, then grouped
    (needs ``relu_on_rows``); ``max_pool_first``: each max over a ball (and the global one)
    by ``max``, not ``amax`` (off: measured no faster, module doc)."""

    native_fps: bool = True
    native_ball: bool = True
    relu_on_rows: bool = True
    first_layer_before_grouping: bool = True
    max_pool_first: bool = False


_DEFAULT_PATHS = Paths()
#: every part in its direct form: the torch loops, the grouped rows through each whole MLP
TORCH_LOOPS = Paths(False, False, False, False, False)


def current_paths() -> Paths:
    """The :class:`Paths` in force in this thread (:func:`using`; the default: all on)."""
    return getattr(_paths, "now", _DEFAULT_PATHS)


@contextmanager
def using(paths: Paths):
    """Run the encoder by ``paths`` within it, in this thread."""
    if paths.first_layer_before_grouping and not paths.relu_on_rows:
        raise ValueError("first_layer_before_grouping needs relu_on_rows")
    before = current_paths()
    _paths.now = paths
    try:
        yield
    finally:
        _paths.now = before


def torch_loops():
    """``using(TORCH_LOOPS)``: :func:`farthest_point_sample` and :func:`ball_query` run their
    torch loops and the set abstraction levels their direct form, in this thread, as
    ``DEEPCAD_LIT_NATIVE=0`` makes the loops everywhere: the code path that
    ``benchmarks/pc2cad.py`` times beside the default one and the tests compare with it."""
    return using(TORCH_LOOPS)


def _kernel_for(points: torch.Tensor, part: str) -> ModuleType | None:
    """The compiled loops where they apply to ``points`` (a CPU tensor of float32 or float64)
    and :func:`current_paths` has ``part`` on; else None."""
    if not getattr(current_paths(), part) or points.device.type != "cpu" or \
            points.dtype not in (torch.float32, torch.float64):
        return None
    return native_kernel()


_pool: ThreadPoolExecutor | None = None
_pool_lock = threading.Lock()


def _split(n: int, fn: Callable[[int, int], object]) -> None:
    """``fn(lo, hi)`` over 0:n, in as many contiguous parts as torch has threads, run on a
    thread pool (the compiled loops release the GIL); one call where there is one thread."""
    global _pool
    parts = min(n, torch.get_num_threads())
    if parts <= 1:
        fn(0, n)
        return
    with _pool_lock:
        if _pool is None or _pool._max_workers < parts:
            _pool = ThreadPoolExecutor(max_workers=parts, thread_name_prefix="pointnet2")
    bounds = [n * i // parts for i in range(parts + 1)]
    for future in [_pool.submit(fn, lo, hi) for lo, hi in zip(bounds[:-1], bounds[1:])]:
        future.result()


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
    kernel = _kernel_for(points, "native_fps")
    if kernel is not None:
        return _fps_native(kernel, points, n, start)
    return _fps_torch(points, n, start)


def _fps_native(kernel, points: torch.Tensor, n: int, start: int) -> torch.Tensor:
    """:func:`farthest_point_sample` by the compiled loop, the batch split over torch's
    threads."""
    x, y, z = (c.contiguous().numpy() for c in points.detach().unbind(-1))
    out = torch.empty((points.shape[0], n), dtype=torch.long)
    dest = out.numpy()
    _split(points.shape[0], lambda lo, hi: kernel.fps(x[lo:hi], y[lo:hi], z[lo:hi],
                                                       dest[lo:hi], start))
    return out


def _fps_torch(points: torch.Tensor, n: int, start: int) -> torch.Tensor:
    """:func:`farthest_point_sample` in torch: one pass of batched operations per index."""
    b, n_points, _ = points.shape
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
    kernel = _kernel_for(points, "native_ball")
    # under autocast the matrix product (hence the test) is in the lower precision: torch's
    if kernel is not None and centres.dtype == points.dtype and \
            centres.device == points.device and not torch.is_autocast_enabled("cpu"):
        return _ball_query_native(kernel, points, centres, radius, k)
    return _ball_query_torch(points, centres, radius, k)


def _ball_tests(points: torch.Tensor, centres: torch.Tensor, radius: float):
    """The blocks of the ball query's test ``lhs < rhs`` (module doc): (lo, hi, lhs (b', S,
    N), rhs (b', S, 1)) for the clouds lo:hi, blocked by :data:`BALL_QUERY_BLOCK`."""
    b, n, _ = points.shape
    s = centres.shape[1]
    step = max(1, BALL_QUERY_BLOCK // max(1, s * n))
    r2 = float(radius) ** 2
    p_sq = points.square().sum(-1)                                       # (B, N)
    c_sq = centres.square().sum(-1)                                      # (B, S)
    for lo in range(0, b, step):
        p, c = points[lo:lo + step], centres[lo:lo + step]
        # |p - c|^2 < r^2  <=>  |p|^2 - 2 c.p < r^2 - |c|^2: one fused matrix product
        lhs = torch.baddbmm(p_sq[lo:lo + step].unsqueeze(1), c, p.transpose(1, 2), alpha=-2)
        yield lo, lo + p.shape[0], lhs, (r2 - c_sq[lo:lo + step]).unsqueeze(-1)


def _nearest(points: torch.Tensor, centres: torch.Tensor) -> torch.Tensor:
    """(b, N, 3), (b, S, 3) -> (b, S, 1): each centre's nearest point (the difference form)."""
    d = ((centres.unsqueeze(2) - points.unsqueeze(1)) ** 2).sum(-1)
    return d.argmin(-1, keepdim=True)


def _ball_query_native(kernel, points: torch.Tensor, centres: torch.Tensor, radius: float,
                       k: int) -> torch.Tensor:
    """:func:`ball_query` choosing from torch's test values by the compiled loop (it stops
    at the k-th point found), the clouds of a block split over torch's threads."""
    out = torch.empty((points.shape[0], centres.shape[1], k), dtype=torch.long)
    dest = out.numpy()
    for lo, hi, lhs, rhs in _ball_tests(points, centres, radius):
        lhs_np, rhs_np = lhs.numpy(), rhs.squeeze(-1).contiguous().numpy()
        _split(hi - lo, lambda a, z: kernel.first_in_ball(lhs_np[a:z], rhs_np[a:z],
                                                          dest[lo + a:lo + z]))
        block = out[lo:hi]
        empty = block[..., :1] < 0
        if bool(empty.any()):                # no point in the ball: its nearest point
            head = _nearest(points[lo:hi], centres[lo:hi])
            block.copy_(torch.where(empty, head, block))
    return out


def _ball_query_torch(points: torch.Tensor, centres: torch.Tensor, radius: float, k: int
                      ) -> torch.Tensor:
    """:func:`ball_query` in torch: every point of a row ranked (``topk``)."""
    b, n, _ = points.shape
    k_eff = min(k, n)
    out = torch.empty((b, centres.shape[1], k), dtype=torch.long, device=points.device)
    order = torch.arange(n, dtype=torch.int32, device=points.device)
    for lo, hi, lhs, rhs in _ball_tests(points, centres, radius):
        inside = lhs < rhs                                               # (b', S, N)
        # index order among the points inside; n (past every index) for those outside
        ranked = torch.where(inside, order, n)
        first = ranked.topk(k_eff, dim=-1, largest=False, sorted=True).values
        head = first[..., :1]
        empty = head == n
        if bool(empty.any()):                # no point in the ball: its nearest point
            head = torch.where(empty, _nearest(points[lo:hi], centres[lo:hi]).to(head.dtype),
                               head)
        first = torch.where(first < n, first, head)
        if k_eff < k:                        # fewer points than k: pad with the first one
            first = torch.cat([first, head.expand(-1, -1, k - k_eff)], dim=-1)
        out[lo:hi] = first.long()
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

    def forward(self, x: torch.Tensor, first_applied: bool = False) -> torch.Tensor:
        """(..., C_in) -> (..., C_out); ``first_applied``: ``x`` is the first Linear's output
        already (:class:`SetAbstraction` applies it before grouping). The rows go through
        as one (rows, C) matrix, each ReLU in place on its BatchNorm's output (on a view of
        it, the direct form, autograd copies the whole gradient back in the backward pass)."""
        if not current_paths().relu_on_rows:
            for layer in list(self)[1 if first_applied else 0:]:
                x = layer(x)
            return x
        shape = x.shape
        h = x.reshape(-1, shape[-1])
        for i in range(0, len(self), 3):
            if i or not first_applied:
                h = self[i](h)
            h = torch.relu_(nn.BatchNorm1d.forward(self[i + 1], h))
        return h.reshape(*shape[:-1], h.shape[-1])


class _ChannelsLastBatchNorm(nn.BatchNorm1d):
    """BatchNorm1d over the last dimension of (..., C)."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        shape = x.shape
        return super().forward(x.reshape(-1, shape[-1])).reshape(shape)


def _max_pool(x: torch.Tensor, dim: int) -> torch.Tensor:
    """The maximum over ``dim``: ``max`` (its gradient to the first maximal element) where
    :func:`current_paths` has ``max_pool_first`` on, else ``amax`` (its gradient split evenly
    among equal maxima, in the backward pass a mask, its count and a division over the whole
    grouped tensor). The same values; the same gradients of the parameters wherever the
    tied elements are copies of one row (module doc)."""
    if current_paths().max_pool_first:
        return x.max(dim=dim).values
    return x.amax(dim=dim)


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
            return None, _max_pool(self.mlp(grouped), 1)
        with torch.no_grad():
            centre_idx = farthest_point_sample(xyz.detach(), self.n_centres)
        centres = gather_points(xyz, centre_idx)                          # (B, S, 3)
        neighbours = ball_query(xyz.detach(), centres.detach(), self.radius, self.k)
        if current_paths().first_layer_before_grouping:
            return centres, self._grouped_first_layer(xyz, features, centres, neighbours)
        local = (gather_points(xyz, neighbours) - centres.unsqueeze(2)) / self.radius
        if features is not None:
            local = torch.cat([local, gather_points(features, neighbours)], dim=-1)
        return centres, self.mlp(local).amax(dim=2)                       # (B, S, C')

    def _grouped_first_layer(self, xyz: torch.Tensor, features: torch.Tensor | None,
                             centres: torch.Tensor, neighbours: torch.Tensor) -> torch.Tensor:
        """The level's MLP and max with its first Linear applied to the points before
        they are grouped (module doc): ``W [(p - c) / r, f] = W_p p / r + W_f f - W_p c / r``,
        so that the layer runs on the N points, not on the S x k grouped rows."""
        weight = self.mlp[0].weight                                        # (C1, 3 + C)
        w_xyz = weight[:, :3] / self.radius
        per_point = xyz @ w_xyz.T                                          # (B, N, C1)
        if features is not None:
            per_point = torch.addmm(per_point.reshape(-1, weight.shape[0]),
                                    features.reshape(-1, features.shape[-1]),
                                    weight[:, 3:].T).reshape(per_point.shape)
        h = gather_points(per_point, neighbours) - (centres @ w_xyz.T).unsqueeze(2)
        return _max_pool(self.mlp(h, first_applied=True), 2)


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
           "ball_query", "gather_points", "BALL_QUERY_BLOCK", "Paths", "TORCH_LOOPS", "using",
           "torch_loops", "current_paths", "native_kernel", "NATIVE_ENV"]

"""PointNet++ in plain torch: farthest point sampling and ball query against brute-force numpy
references, the encoder's shape, range, eval-mode determinism and gradient flow."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from deepcad_lit.models import PointNet2Encoder
from deepcad_lit.models import pointnet2 as P

# a small configuration: the same levels, fewer points (the test's time)
SMALL = dict(centres=(64, 32, 16), radii=(0.1, 0.2, 0.4), k=8,
             mlps=((8, 8, 16), (16, 16, 32), (32, 32, 64), (64, 64, 128)), head=(64, 32))


def fps_reference(points: np.ndarray, n: int, start: int = 0) -> np.ndarray:
    """One cloud (N, 3) -> (n,): the definition, written the slow way."""
    chosen = [start]
    for _ in range(n - 1):
        best, best_d = None, -1.0
        for j in range(len(points)):          # the lowest index wins a tie (strict >)
            d = min(float(((points[j] - points[c]) ** 2).sum()) for c in chosen)
            if d > best_d:
                best, best_d = j, d
        chosen.append(best)
    return np.array(chosen)


def ball_reference(points: np.ndarray, centres: np.ndarray, radius: float, k: int
                   ) -> np.ndarray:
    """(N, 3), (S, 3) -> (S, k): the first k points in index order strictly within the
    radius, padded with the first one found (the nearest point where the ball is empty)."""
    out = np.zeros((len(centres), k), dtype=np.int64)
    for s, c in enumerate(centres):
        d = ((points - c) ** 2).sum(-1)
        found = [j for j in range(len(points)) if d[j] < radius ** 2][:k]
        if not found:
            found = [int(np.argmin(d))]
        out[s] = found + [found[0]] * (k - len(found))
    return out


@pytest.mark.parametrize("start", [0, 5])
def test_farthest_point_sample_equals_the_reference(start):
    rng = np.random.default_rng(0)
    clouds = rng.uniform(-1, 1, size=(3, 60, 3))
    got = P.farthest_point_sample(torch.as_tensor(clouds), 20, start=start)
    assert got.shape == (3, 20) and got.dtype == torch.long
    for b in range(3):
        np.testing.assert_array_equal(got[b].numpy(), fps_reference(clouds[b], 20, start))
    assert (got[:, 0] == start).all()
    assert all(len(set(row.tolist())) == 20 for row in got)        # distinct points


def test_farthest_point_sample_ties_go_to_the_lowest_index():
    # a 4 x 4 grid: many points at the same distance, every tie decided by the index
    g = np.stack(np.meshgrid(np.arange(4.0), np.arange(4.0), [0.0], indexing="ij"),
                 -1).reshape(-1, 3)
    got = P.farthest_point_sample(torch.as_tensor(g)[None], 16)[0].numpy()
    np.testing.assert_array_equal(got, fps_reference(g, 16))
    assert got[:2].tolist() == [0, 15]          # the far corner; then ties: lowest index
    # float32 and float64 agree here (exact small integers)
    np.testing.assert_array_equal(
        P.farthest_point_sample(torch.as_tensor(g, dtype=torch.float32)[None], 16)[0].numpy(),
        got)


def test_farthest_point_sample_rejects_bad_arguments():
    pts = torch.rand(1, 10, 3)
    for bad in (dict(n=0), dict(n=11), dict(n=3, start=10)):
        with pytest.raises(ValueError):
            P.farthest_point_sample(pts, **bad)
    with pytest.raises(ValueError, match="expected"):
        P.farthest_point_sample(torch.rand(10, 3), 2)


@pytest.mark.parametrize("radius,k", [(0.3, 8), (0.6, 16), (2.0, 5)])
def test_ball_query_equals_the_reference(radius, k):
    rng = np.random.default_rng(1)
    clouds = rng.uniform(-1, 1, size=(2, 200, 3))
    centres_idx = rng.choice(200, size=(2, 30), replace=False)
    centres = np.stack([clouds[b, centres_idx[b]] for b in range(2)])
    got = P.ball_query(torch.as_tensor(clouds), torch.as_tensor(centres), radius, k)
    assert got.shape == (2, 30, k) and got.dtype == torch.long
    for b in range(2):
        np.testing.assert_array_equal(got[b].numpy(),
                                      ball_reference(clouds[b], centres[b], radius, k))


def test_ball_query_padding_empty_balls_and_blocks(monkeypatch):
    rng = np.random.default_rng(2)
    pts = rng.uniform(-1, 1, size=(3, 40, 3))
    # centres off the cloud: some balls are empty (their nearest point), some partly filled
    centres = rng.uniform(-1.5, 1.5, size=(3, 25, 3))
    # k larger than the cloud: the first found repeats
    for k, radius in ((6, 0.25), (50, 0.8)):
        want = np.stack([ball_reference(pts[b], centres[b], radius, k) for b in range(3)])
        # blocks of one cloud at a time give the same answer as one block
        monkeypatch.setattr(P, "BALL_QUERY_BLOCK", 1)
        small = P.ball_query(torch.as_tensor(pts), torch.as_tensor(centres), radius, k)
        monkeypatch.setattr(P, "BALL_QUERY_BLOCK", 1 << 22)
        whole = P.ball_query(torch.as_tensor(pts), torch.as_tensor(centres), radius, k)
        np.testing.assert_array_equal(small.numpy(), want)
        np.testing.assert_array_equal(whole.numpy(), want)
    empty = (((pts[:, None] - centres[:, :, None]) ** 2).sum(-1) >= 0.25 ** 2).all(-1)
    assert empty.any() and (~empty).any()           # both cases were exercised


def test_encoder_shape_range_and_eval_determinism():
    torch.manual_seed(0)
    net = PointNet2Encoder(out_dim=24, **SMALL).eval()
    x = torch.rand(5, 256, 3) * 1.5 - 0.75
    with torch.no_grad():
        z = net(x)
        assert z.shape == (5, 24) and z.dtype == torch.float32
        assert (z.abs() < 1).all()                                 # tanh
        torch.testing.assert_close(net(x), z, rtol=0, atol=0)      # deterministic
        # eval mode: an item's latent does not depend on the rest of its batch
        torch.testing.assert_close(net(x[2:3]), z[2:3], rtol=1e-5, atol=1e-6)
        assert not torch.allclose(z[0], z[1])                      # inputs matter
    assert net.config["centres"] == [64, 32, 16] and net.config["out_dim"] == 24
    rebuilt = PointNet2Encoder(**net.config)
    assert sum(p.numel() for p in rebuilt.parameters()) == sum(p.numel() for p in net.parameters())


def test_encoder_gradients_reach_every_parameter_and_training_lowers_the_loss():
    torch.manual_seed(0)
    net = PointNet2Encoder(out_dim=8, in_features=3, **SMALL).train()
    x = torch.cat([torch.rand(3, 128, 3) - 0.5, torch.nn.functional.normalize(
        torch.randn(3, 128, 3), dim=-1)], dim=-1)
    target = torch.rand(3, 8) - 0.5
    loss = ((net(x) - target) ** 2).mean()
    loss.backward()
    for name, p in net.named_parameters():
        assert p.grad is not None and torch.isfinite(p.grad).all(), name
        assert p.grad.abs().sum() > 0, name
    opt = torch.optim.Adam(net.parameters(), lr=1e-2)
    first = float(loss.detach())
    for _ in range(20):
        opt.zero_grad()
        loss = ((net(x) - target) ** 2).mean()
        loss.backward()
        opt.step()
    assert loss.item() < 0.3 * first


def test_encoder_rejects_inputs_of_the_wrong_width():
    net = PointNet2Encoder(out_dim=8, in_features=3, **SMALL)
    with pytest.raises(ValueError, match=r"expected \(B, N, 6\)"):
        net(torch.rand(2, 256, 3))
    with pytest.raises(ValueError, match="MLPs"):
        PointNet2Encoder(centres=(64, 32), radii=(0.1, 0.2), mlps=((8,), (8,)))


def test_the_supplement_configuration_by_default():
    net = PointNet2Encoder()
    assert net.config["centres"] == [512, 256, 128]
    assert net.config["radii"] == [0.1, 0.2, 0.4]
    assert net.out_dim == 256 and isinstance(net.head[-1], torch.nn.Tanh)


# --- the compiled loops (numba) against the torch loops and the references -----------------

def _clouds_with_ties(seed: int, b: int = 3, n: int = 300) -> np.ndarray:
    """Random clouds, every other one snapped to a coarse grid (many equal distances)."""
    rng = np.random.default_rng(seed)
    clouds = rng.uniform(-0.75, 0.75, size=(b, n, 3))
    clouds[::2] = np.round(clouds[::2] * 4) / 4
    return clouds


@pytest.fixture()
def kernel():
    k = P.native_kernel()
    if k is None:
        pytest.skip(f"no compiled loops here: {P.native_unavailable_reason}")
    return k


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("threads", [1, 2])
def test_compiled_fps_equals_the_torch_loop_and_the_reference(kernel, dtype, threads):
    before = torch.get_num_threads()
    torch.set_num_threads(threads)
    try:
        for seed, start in ((0, 0), (1, 7), (2, 299)):
            clouds = torch.as_tensor(_clouds_with_ties(seed).astype(dtype))
            got = P.farthest_point_sample(clouds, 64, start=start)
            with P.torch_loops():
                want = P.farthest_point_sample(clouds, 64, start=start)
            torch.testing.assert_close(got, want, rtol=0, atol=0)
            assert got.dtype == torch.long and (got[:, 0] == start).all()
        g = torch.as_tensor(np.stack(np.meshgrid(np.arange(4.0), np.arange(4.0), [0.0],
                                                 indexing="ij"), -1).reshape(1, -1, 3)
                            .astype(dtype))
        np.testing.assert_array_equal(P.farthest_point_sample(g, 16)[0].numpy(),
                                      fps_reference(g[0].numpy(), 16))
    finally:
        torch.set_num_threads(before)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("threads", [1, 2])
def test_compiled_ball_query_equals_the_torch_one(kernel, dtype, threads, monkeypatch):
    monkeypatch.setattr(torch, "get_num_threads", lambda: threads)    # the split, not torch's
    rng = np.random.default_rng(3)
    pts = torch.as_tensor(_clouds_with_ties(4, b=4, n=200).astype(dtype))
    on_cloud = P.gather_points(pts, P.farthest_point_sample(pts, 40))
    off_cloud = torch.as_tensor(rng.uniform(-1.5, 1.5, size=(4, 10, 3)).astype(dtype))
    centres = torch.cat([on_cloud, off_cloud], 1)        # some balls empty, some partly full
    for radius, k in ((0.1, 8), (0.25, 16), (0.8, 300)):  # 300 > n: padded with the first
        with P.torch_loops():
            want = P.ball_query(pts, centres, radius, k)
        for block in (1, 1 << 22):
            monkeypatch.setattr(P, "BALL_QUERY_BLOCK", block)
            torch.testing.assert_close(P.ball_query(pts, centres, radius, k), want,
                                       rtol=0, atol=0)
        np.testing.assert_array_equal(
            want[1].numpy(), ball_reference(pts[1].numpy(), centres[1].numpy(), radius, k))


@pytest.mark.parametrize("paths", [P.Paths(), P.Paths(max_pool_first=True)])
def test_the_default_paths_give_the_direct_forms_loss_and_gradients(paths):
    # the first Linear before grouping, ReLU on the rows; max pooling by max (its gradient
    # to the first of tied copies, amax's split among them: the same parameter gradients).
    # float64: the two orders of the same arithmetic agree to rounding; float32 rounding
    # moves a gradient as much as the thread count does (the max and BatchNorm amplify it)
    torch.manual_seed(0)
    net = PointNet2Encoder(out_dim=8, in_features=3, **SMALL).double().train()
    x = torch.cat([torch.rand(4, 256, 3) * 1.5 - 0.75,
                   torch.nn.functional.normalize(torch.randn(4, 256, 3), dim=-1)], -1).double()
    target = torch.rand(4, 8).double() - 0.5

    def loss_and_grads():
        net.zero_grad()
        loss = ((net(x) - target) ** 2).mean()
        loss.backward()
        return loss.detach(), [p.grad.clone() for p in net.parameters()]

    with P.torch_loops():
        want, want_grads = loss_and_grads()
    with P.using(paths):
        got, grads = loss_and_grads()
    torch.testing.assert_close(got, want, rtol=1e-12, atol=0)
    for g, w in zip(grads, want_grads):
        torch.testing.assert_close(g, w, rtol=1e-9, atol=1e-12)
    net.eval()
    with torch.no_grad(), P.torch_loops():
        want = net(x)
    with torch.no_grad(), P.using(paths):
        torch.testing.assert_close(net(x), want, rtol=1e-12, atol=1e-12)


def test_native_off_by_the_environment_gives_the_torch_loops(monkeypatch):
    from conftest import native_off
    native_off(monkeypatch, P._KERNEL)
    monkeypatch.setattr(P, "native_unavailable_reason", None)
    assert P.native_kernel() is None and "DEEPCAD_LIT_NATIVE" in P.native_unavailable_reason
    clouds = torch.as_tensor(_clouds_with_ties(5))
    np.testing.assert_array_equal(P.farthest_point_sample(clouds, 10)[1].numpy(),
                                  fps_reference(clouds[1].numpy(), 10))

"""COV, MMD, JSD (deepcad_lit.metrics.generation / functional) against plain numpy / scipy
references written here, and every metric's states under DDP (two gloo processes on CPU).

Distances agree to an absolute 1e-6 (see tests/test_metrics_chamfer.py); COV exactly; JSD to
1e-12.
"""

from __future__ import annotations

import doctest
import os
import tempfile
from pathlib import Path

import numpy as np
import pytest
import scipy.spatial.distance
import torch
import torch.distributed as dist
import torch.multiprocessing as mp

from deepcad_lit.cad import macro
from deepcad_lit.metrics import (ChamferDistance, CommandAccuracy, Coverage, GenerationMetrics,
                                 InvalidRatio, JensenShannonDivergence,
                                 MinimumMatchingDistance, ParameterAccuracy)
from deepcad_lit.metrics import accuracy as accuracy_module
from deepcad_lit.metrics import functional as F
from deepcad_lit.metrics import generation as generation_module

ATOL = 1e-6
RES = 28


# --- plain references ------------------------------------------------------------------------

def np_normalize(clouds: np.ndarray) -> np.ndarray:
    """Each cloud / max |coordinate|, no centring."""
    clouds = np.asarray(clouds, np.float64)
    return clouds / np.abs(clouds).max(axis=(1, 2), keepdims=True)


def np_chamfer_matrix(gen: np.ndarray, ref: np.ndarray) -> np.ndarray:
    out = np.empty((len(gen), len(ref)))
    for i, x in enumerate(np.asarray(gen, np.float64)):
        for j, y in enumerate(np.asarray(ref, np.float64)):
            d = ((x[:, None, :] - y[None, :, :]) ** 2).sum(-1)
            out[i, j] = d.min(axis=1).mean() + d.min(axis=0).mean()
    return out


def np_cov_mmd(gen: np.ndarray, ref: np.ndarray) -> tuple[float, float]:
    d = np_chamfer_matrix(gen, ref)
    cov = len(set(np.argmin(d, axis=1).tolist())) / len(ref)
    mmd = float(np.mean(np.min(d, axis=0)))
    return cov, mmd


def np_occupancy(clouds: np.ndarray, res: int = RES) -> np.ndarray:
    """Brute force: each point counted at its nearest node of the res^3 grid of
    linspace(-1, 1, res) per axis, by its distance to every node (the release's grid)."""
    pts = np.asarray(clouds, np.float64).reshape(-1, 3)
    axis = np.linspace(-1, 1, res)
    nodes = np.stack(np.meshgrid(axis, axis, axis, indexing="ij"), -1).reshape(-1, 3)
    counts = np.zeros(len(nodes))
    for start in range(0, len(pts), 256):
        d = ((pts[start:start + 256, None, :] - nodes[None]) ** 2).sum(-1)
        np.add.at(counts, d.argmin(axis=1), 1)
    return counts


def np_jsd(gen: np.ndarray, ref: np.ndarray, res: int = RES) -> float:
    # scipy's jensenshannon is the JS *distance*, the square root of the divergence.
    return float(scipy.spatial.distance.jensenshannon(np_occupancy(gen, res),
                                                      np_occupancy(ref, res), base=2) ** 2)


def clouds(seed: int, n: int, points: int, scale: float = 1.0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return (torch.rand(n, points, 3, generator=g) * 2 - 1) * scale


def test_doctests():
    for module in (F, generation_module, accuracy_module):
        assert doctest.testmod(module).failed == 0


# --- functional ------------------------------------------------------------------------------

@pytest.mark.parametrize("normalize", [True, False])
def test_cov_mmd_jsd_against_reference(normalize):
    # Random scales, some beyond the cube, so that normalisation and clipping both matter.
    gen = clouds(0, 12, 90) * torch.linspace(0.3, 1.4, 12)[:, None, None]
    ref = clouds(1, 15, 70) * torch.linspace(0.5, 1.2, 15)[:, None, None]
    g, r = (np_normalize(gen.numpy()), np_normalize(ref.numpy())) if normalize else (
        gen.numpy(), ref.numpy())
    cov, mmd = np_cov_mmd(g, r)
    assert 0.2 < cov < 1                    # several matched, but 12 cannot cover 15
    got_cov, got_mmd = F.coverage_and_mmd(gen, ref, normalize=normalize, chunk=5)
    assert float(got_cov) == cov
    assert float(got_mmd) == pytest.approx(mmd, abs=ATOL)
    assert float(F.coverage(gen, ref, normalize)) == cov
    assert float(F.minimum_matching_distance(gen, ref, normalize)) == pytest.approx(mmd, abs=ATOL)
    jsd = np_jsd(g, r)
    assert 0 < jsd < 1
    assert float(F.jensen_shannon_divergence(gen, ref, normalize)) == pytest.approx(jsd, abs=1e-12)


def test_normalize_clouds_scales_by_the_largest_coordinate_without_centring():
    x = clouds(2, 4, 30) * 3 + 0.5
    got = F.normalize_clouds(x)
    np.testing.assert_allclose(got.numpy(), np_normalize(x.numpy()), rtol=1e-6, atol=0)
    assert torch.allclose(got.abs().amax(dim=(1, 2)), torch.ones(4))
    assert F.normalize_clouds(torch.zeros(1, 5, 3)).abs().max() == 0     # no division by 0


def test_point_occupancy_counts_each_point_at_its_nearest_grid_node():
    pts = torch.tensor([[[-5.0, 0.01, 2.0], [1.0, 1.0, 1.0], [-1.0, -1.0, -1.0],
                         [0.999, -0.999, 0.02], [0.03, -0.03, 0.5]]])
    np.testing.assert_array_equal(F.point_occupancy(pts).numpy(), np_occupancy(pts.numpy()))
    counts = F.point_occupancy(pts).reshape(RES, RES, RES)
    # nodes at -1 + 2k/27 (0 lies halfway between 13 and 14): 0.01, 0.02 and 0.03 are
    # nearest node 14, -0.03 node 13, 0.5 node 20 (0.4815); outside points on the border
    assert counts[0, 14, 27] == 1 and counts[27, 27, 27] == 1 and counts[0, 0, 0] == 1
    assert counts[27, 0, 14] == 1 and counts[14, 13, 20] == 1 and counts.sum() == 5
    rng = np.random.default_rng(5)
    cloud = torch.as_tensor(rng.uniform(-1, 1, (3, 400, 3)))
    np.testing.assert_array_equal(F.point_occupancy(cloud).numpy(), np_occupancy(cloud.numpy()))


def test_jsd_is_the_releases_on_uniform_clouds():
    """The figures the issue gives for two sets of uniform random clouds: the release's
    nearest-node grid gives 0.7129 where equal cells gave 0.7276 (not reproduced here bit for
    bit: the issue's clouds are not kept; see the release_protocol test for an exact one)."""
    a, b = clouds(11, 30, 500), clouds(12, 20, 500)
    assert float(F.jensen_shannon_divergence(a, b)) == pytest.approx(
        np_jsd(np_normalize(a.numpy()), np_normalize(b.numpy())), abs=1e-12)


def test_a_set_against_itself():
    x = clouds(3, 9, 60)
    cov, mmd = F.coverage_and_mmd(x, x)
    assert float(cov) == 1.0
    assert 0 <= float(mmd) < ATOL
    assert float(F.jensen_shannon_divergence(x, x)) == 0.0


def test_precomputed_distances_and_empty_sets():
    d = torch.tensor([[0.3, 0.1, 0.9], [0.5, 0.2, 0.8]])
    cov, mmd = F.coverage_and_mmd(None, None, distances=d)
    assert float(cov) == pytest.approx(1 / 3)        # both generated pick reference 1
    assert float(mmd) == pytest.approx((0.3 + 0.1 + 0.8) / 3)
    x = clouds(4, 3, 10)
    assert all(v.isnan() for v in F.coverage_and_mmd(x[:0], x))
    assert all(v.isnan() for v in F.coverage_and_mmd(x, x[:0]))
    assert F.jensen_shannon_divergence(x[:0], x).isnan()


# --- metric classes --------------------------------------------------------------------------

def test_classes_against_reference_over_several_updates_with_empty_ones():
    gen, ref = clouds(5, 10, 80, scale=0.8), clouds(6, 6, 64, scale=1.3)
    g, r = np_normalize(gen.numpy()), np_normalize(ref.numpy())
    cov, mmd = np_cov_mmd(g, r)
    jsd = np_jsd(g, r)
    metrics = [Coverage(), MinimumMatchingDistance(), JensenShannonDivergence(),
               GenerationMetrics(chunk=4)]
    for m in metrics:
        m.update(gen[:0], ref[:2])                   # B = 0 on either side
        m.update(gen[:4], ref[:0])
        m.update(gen[4:], ref[2:])
    assert float(metrics[0].compute()) == cov
    assert float(metrics[1].compute()) == pytest.approx(mmd, abs=ATOL)
    assert float(metrics[2].compute()) == pytest.approx(jsd, abs=1e-12)
    together = metrics[3].compute()
    assert float(together["cov"]) == cov
    assert float(together["mmd"]) == pytest.approx(mmd, abs=ATOL)
    assert float(together["jsd"]) == pytest.approx(jsd, abs=1e-12)


def test_classes_without_normalisation_and_on_one_empty_set():
    gen, ref = clouds(7, 5, 40, scale=0.9), clouds(8, 4, 40, scale=0.9)
    cov, mmd = np_cov_mmd(gen.numpy(), ref.numpy())
    metric = GenerationMetrics(normalize=False, backend="torch")
    metric.update(gen, ref)
    values = metric.compute()
    assert float(values["cov"]) == cov
    assert float(values["mmd"]) == pytest.approx(mmd, abs=ATOL)
    assert float(values["jsd"]) == pytest.approx(np_jsd(gen.numpy(), ref.numpy()), abs=1e-12)
    only_generated = Coverage()
    only_generated.update(gen, ref[:0])
    assert only_generated.compute().isnan()


def test_a_set_against_itself_through_the_classes():
    x = clouds(9, 8, 50)
    metric = GenerationMetrics()
    metric.update(x, x)
    values = metric.compute()
    assert float(values["cov"]) == 1.0
    assert 0 <= float(values["mmd"]) < ATOL
    assert float(values["jsd"]) == 0.0


def test_cloud_sizes_must_agree_within_a_set():
    metric = Coverage()
    metric.update(clouds(10, 2, 30), clouds(11, 2, 20))
    with pytest.raises(ValueError, match="same count"):
        metric.update(clouds(12, 2, 31), clouds(13, 2, 20))
    with pytest.raises(ValueError, match="backend"):
        Coverage(backend="cuda")


# --- DDP: two gloo processes give what one process gives --------------------------------------

def _ddp_data(points: int, n_models: int, n_gen: int, n_ref: int) -> dict:
    """Everything the metrics take, deterministic."""
    rng = np.random.default_rng(0)
    gt = np.full((n_models, macro.MAX_TOTAL_LEN, macro.N_COLS), macro.PAD_VAL, np.int64)
    gt[..., 0] = macro.EOS_IDX
    for k in range(n_models):
        n = int(rng.integers(1, 30))
        cmd = rng.choice([macro.LINE_IDX, macro.ARC_IDX, macro.CIRCLE_IDX, macro.SOL_IDX,
                          macro.EXT_IDX], size=n)
        gt[k, :n, 0] = cmd
        gt[k, :n, 1:] = np.where(macro.CMD_ARGS_MASK[cmd], rng.integers(0, 256, (n, 16)), -1)
    pred = gt.copy()
    pred[..., 1:] += rng.integers(-4, 5, size=pred[..., 1:].shape)
    pred[..., 0] = np.where(rng.random(pred.shape[:2]) < 0.1, 0, pred[..., 0])
    return {"pred": torch.as_tensor(pred), "gt": torch.as_tensor(gt),
            "cloud_pred": clouds(20, n_models, points), "cloud_gt": clouds(21, n_models, points),
            "valid": torch.as_tensor(rng.random(n_models) < 0.8),
            "gen": clouds(22, n_gen, points, 1.2), "ref": clouds(23, n_ref, points, 0.7)}


def _ddp_metrics() -> dict:
    return {"cmd": CommandAccuracy(), "param": ParameterAccuracy(), "cd": ChamferDistance(),
            "invalid": InvalidRatio(), "cov": Coverage(), "mmd": MinimumMatchingDistance(),
            "jsd": JensenShannonDivergence(), "gen": GenerationMetrics()}


def _ddp_feed(metrics: dict, data: dict, models: slice, gen: slice, ref: slice) -> None:
    for name in ("cmd", "param"):
        metrics[name].update(data["pred"][models], data["gt"][models])
    metrics["cd"].update(data["cloud_pred"][models], data["cloud_gt"][models])
    metrics["invalid"].update(data["valid"][models])
    for name in ("cov", "mmd", "jsd", "gen"):
        metrics[name].update(data["gen"][gen], data["ref"][ref])


def _ddp_values(metrics: dict) -> dict:
    out = {}
    for name, metric in metrics.items():
        value = metric.compute()
        if isinstance(value, dict):
            out.update({f"{name}.{k}": float(v) for k, v in value.items()})
        else:
            out[name] = float(value)
    return out


def _ddp_worker(rank: int, world: int, init_file: str, data_file: str, out_dir: str,
                shares: dict) -> None:
    torch.set_num_threads(1)
    dist.init_process_group("gloo", init_method=f"file://{init_file}", rank=rank,
                            world_size=world)
    try:
        data = torch.load(data_file)
        metrics = _ddp_metrics()
        # Each rank feeds its share, in two updates (one of them may be empty).
        for part in shares[rank]:
            _ddp_feed(metrics, data, *(slice(*s) for s in part))
        torch.save(_ddp_values(metrics), os.path.join(out_dir, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()


def _run_ddp(tmp_path: Path, points: int, n_models: int, n_gen: int, n_ref: int,
             shares: dict) -> None:
    data = _ddp_data(points, n_models, n_gen, n_ref)
    data_file = tmp_path / "data.pt"
    torch.save(data, data_file)
    single = _ddp_metrics()
    _ddp_feed(single, data, slice(None), slice(None), slice(None))
    expected = _ddp_values(single)
    fd, init_file = tempfile.mkstemp(dir=tmp_path, prefix="init-")
    os.close(fd)
    os.remove(init_file)                   # the file store creates it
    mp.spawn(_ddp_worker, args=(2, init_file, str(data_file), str(tmp_path), shares),
             nprocs=2, join=True)
    for rank in range(2):
        got = torch.load(tmp_path / f"rank{rank}.pt")
        assert got.keys() == expected.keys()
        for key, value in expected.items():
            assert got[key] == pytest.approx(value, abs=1e-12, nan_ok=True), (rank, key)
    # The case is not degenerate.
    assert 0 < expected["cov"] < 1 and expected["jsd"] > 0 and 0 < expected["param"] < 1


def test_ddp_two_processes_agree_with_one(tmp_path):
    # (models, generated, reference) ranges per update. Rank 1 sees no generated cloud at
    # all, and its first update has no model: torchmetrics' empty-rank path for list states.
    shares = {0: [((0, 5), (0, 7), (0, 3)), ((5, 9), (7, 7), (3, 4))],
              1: [((9, 9), (7, 7), (4, 6)), ((9, 14), (7, 7), (6, 9))]}
    _run_ddp(tmp_path, points=40, n_models=14, n_gen=7, n_ref=9, shares=shares)


@pytest.mark.slow
def test_ddp_two_processes_agree_with_one_at_size(tmp_path):
    shares = {0: [((0, 40), (0, 15), (0, 10)), ((40, 64), (15, 25), (10, 10))],
              1: [((64, 100), (25, 30), (10, 20)), ((100, 128), (30, 40), (20, 30))]}
    _run_ddp(tmp_path, points=1000, n_models=128, n_gen=40, n_ref=30, shares=shares)


def test_jsd_equals_the_releases_on_its_own_clouds(shared_data):
    """release_protocol/: two sets of clouds and the JSD the release's own code computed."""
    import json
    folder = shared_data / "deepcad" / "release_protocol"
    expected = json.loads((folder / "expected.json").read_text())["jsd"]
    gen = torch.as_tensor(np.load(folder / expected["generated"]))
    ref = torch.as_tensor(np.load(folder / expected["reference"]))
    assert float(F.jensen_shannon_divergence(gen, ref)) == pytest.approx(expected["value"],
                                                                         abs=1e-12)
    metric = JensenShannonDivergence()
    metric.update(gen, ref)
    assert float(metric.compute()) == pytest.approx(expected["value"], abs=1e-12)

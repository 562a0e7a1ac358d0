"""What point cloud to CAD can reach on a data set's test ids, beside its autoencoder: figures
that need no training, and where trained encoders stand among them.

    .venv/bin/python benchmarks/pc2cad_bounds.py --ae AE.ckpt [--data shared0001] \\
        [--ckpt PC2CAD.ckpt ...]

ACC_cmd and ACC_param (the release's protocol: ``deepcad_lit.metrics`` on the 60-row release
vectors against the ground truth, format.md section 5) on the test split, of the vectors that
the autoencoder's decoder makes of:

- ``autoencoder``: the test model's own z (what the encoder's target decodes to);
- ``mean_latent``: the training split's mean z, for every test model (knowing nothing);
- ``nearest_latent``: the z of the training model nearest (L2) to the test model's own z -- an
  oracle retrieval (it reads the test model's vector): what the best copy of one training
  model, chosen by its latent, scores;
- ``nearest_cloud``: the z of the training model whose cloud is nearest to the test model's
  in Chamfer distance (512 of the 2,048 points of each, in the box frame): a retrieval from
  the cloud alone;
- with ``--ckpt`` (encoders trained in the box frame): each encoder's z of the test clouds
  (``encoder_test``) and of the training clouds (``encoder_train``: how well it fits what it
  was trained on), and its test z snapped to the nearest training latent
  (``encoder_snapped``).

Every figure in both decodes (``argmax``, the paper's; ``rules``,
:func:`deepcad_lit.lit.decoding.decode_rules`). The clouds are clean, 2,048 of each model's
8,192-point pool, one fixed draw (as the recipe's training reads them; ``task=evaluate_pc2cad``
reads the 2,048-point cache instead, so its ACC of the same encoder differs by about a point).
No kernel is needed (no invalid ratio, no CD). Prints a table with the CPU's name; the last
line is one JSON object: ``rows`` (name -> decode -> ``acc_cmd``, ``acc_param``, fractions),
``mse`` (each encoder's MSE to the latents, test and train), ``train_ids``, ``test_ids``, ``ae``,
``data``, ``cpu``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from equal_budget import compose_config  # noqa: E402  (the runs' config, composed here)

DECODES = ("argmax", "rules")


def split_arrays(datamodule, split: str) -> dict:
    """ids, clouds (N, 2048, 3), release vectors, representation arrays of one split, in order."""
    out = {"id": [], "points": [], "vec": [], "command": [], "args": []}
    for batch in datamodule.dataloader(split, shuffle=False):
        out["id"] += list(batch["id"])
        for key in ("points", "vec", "command", "args"):
            out[key].append(batch[key])
    return {k: (v if k == "id" else torch.cat(v)) for k, v in out.items()}


def batched(fn, x: torch.Tensor, size: int = 128) -> torch.Tensor:
    return torch.cat([fn(x[i:i + size]) for i in range(0, len(x), size)])


def nearest_cloud(test: torch.Tensor, train: torch.Tensor, n: int = 512) -> torch.Tensor:
    """(T,) index of the training cloud nearest to each test cloud (Chamfer distance, the
    same ``n`` points of each)."""
    pick = torch.randperm(train.shape[1], generator=torch.Generator().manual_seed(0))[:n]
    p, q = train[:, pick, :3].float(), test[:, pick, :3].float()
    best = torch.empty(len(q), dtype=torch.long)
    for i in range(len(q)):
        d = torch.cdist(q[i:i + 1].expand(len(p), -1, -1), p)
        cd = d.min(2).values.square().mean(1) + d.min(1).values.square().mean(1)
        best[i] = cd.argmin()
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0].replace("\n", " "))
    parser.add_argument("--ae", required=True, help="the autoencoder checkpoint (task=train)")
    parser.add_argument("--data", default="shared0001")
    parser.add_argument("--ckpt", action="append", default=[],
                        help="a checkpoint of task=train_pc2cad (repeatable)")
    ns = parser.parse_args()
    from deepcad_lit.lit.frozen import load_frozen_autoencoder
    from deepcad_lit.machine import cpu_name
    from deepcad_lit.metrics import CommandAccuracy, ParameterAccuracy
    from deepcad_lit.tasks.pc2cad import load_model
    from deepcad_lit.tasks.train_pc2cad import build_datamodule

    cfg = compose_config(["task=train_pc2cad", "+experiment=pc2cad_small_data",
                          f"ae_ckpt={Path(ns.ae).resolve()}", f"data={ns.data}",
                          "points.noise_up_to=0", "points.jitter=0", "points.frame=bbox"])
    dm = build_datamodule(cfg, batch_size=64)
    dm.prepare_data()
    dm.setup(None)
    train, test = split_arrays(dm, "train"), split_arrays(dm, "test")
    ae = load_frozen_autoencoder(ns.ae)
    with torch.no_grad():
        z_train = torch.cat([ae.encode(train["command"][i:i + 128], train["args"][i:i + 128])
                             for i in range(0, len(train["id"]), 128)])
        z_test = ae.encode(test["command"], test["args"])

    def score(z: torch.Tensor, gt: torch.Tensor) -> dict:
        out = {}
        for decode in DECODES:
            pred = batched(lambda x: ae.decode_vectors(x, decode), z)
            cmd, param = CommandAccuracy(), ParameterAccuracy(3)
            cmd.update(pred, gt)
            param.update(pred, gt)
            out[decode] = {"acc_cmd": float(cmd.compute()), "acc_param": float(param.compute())}
        return out

    rows = {"autoencoder": score(z_test, test["vec"]),
            "mean_latent": score(z_train.mean(0, keepdim=True).expand(len(z_test), -1),
                                 test["vec"]),
            "nearest_latent": score(z_train[torch.cdist(z_test, z_train).argmin(1)],
                                    test["vec"]),
            "nearest_cloud": score(z_train[nearest_cloud(test["points"], train["points"])],
                                   test["vec"])}
    mse = {}
    for k, path in enumerate(ns.ckpt):
        model = load_model(path)
        if model.cloud_frame != "bbox":
            sys.exit(f"--ckpt {path}: trained on clouds in the {model.cloud_frame} frame; "
                     "this benchmark reads the box frame")
        name = f"encoder{k}"
        with torch.no_grad():
            zh_test = model(test["points"].float())
            zh_train = batched(lambda x: model(x.float()), train["points"], 64)
        rows[f"{name}_test"] = score(zh_test, test["vec"])
        rows[f"{name}_train"] = score(zh_train, train["vec"])
        rows[f"{name}_snapped"] = score(z_train[torch.cdist(zh_test, z_train).argmin(1)],
                                        test["vec"])
        mse[name] = {"ckpt": str(path), "test": float(((zh_test - z_test) ** 2).mean()),
                     "train": float(((zh_train - z_train) ** 2).mean())}
    cpu = cpu_name()
    print(f"machine: {cpu}; data {ns.data}: {len(train['id'])} training, {len(test['id'])} test "
          f"ids; autoencoder {ns.ae}")
    print(f"{'':<22} {'argmax cmd':>10} {'param':>6} {'rules cmd':>10} {'param':>6}")
    for name, r in rows.items():
        print(f"{name:<22} {100 * r['argmax']['acc_cmd']:>10.2f} "
              f"{100 * r['argmax']['acc_param']:>6.2f} {100 * r['rules']['acc_cmd']:>10.2f} "
              f"{100 * r['rules']['acc_param']:>6.2f}")
    for name, m in mse.items():
        print(f"{name}: {m['ckpt']}; MSE to the latents test {m['test']:.3f}, train "
              f"{m['train']:.3f}")
    print("(%; release protocol; ACC of the training clouds against the training vectors)")
    print(json.dumps({"rows": rows, "mse": mse, "train_ids": len(train["id"]),
                      "test_ids": len(test["id"]), "ae": str(ns.ae), "data": ns.data,
                      "cpu": cpu}))


if __name__ == "__main__":
    main()

"""Where in the latent space the decoder builds: the valid share of latents near the training
latents, between them, and of GANs' samples, each decoded and built by the release's protocol.

    .venv/bin/python benchmarks/latent_validity.py --ae AE.ckpt [--gan LGAN.ckpt ...] \\
        [--n 200] [--noise 0.05 0.1 0.2 0.5] [--seed 0] [--workers N]

Why: uniform z decodes to models that build ~18% of the time, the GANs' samples
to 42-66% after any training the main job affords, the training models themselves 100%. Whether a
GAN's samples fail because they land *between* the training latents (where the decoder was
never trained) or *near* them (where it is not robust) decides the remedy: a better GAN, or a
decoder trained to be robust around its latents. So, for ``--n`` latents a set:

- ``train``: training latents (``task=encode``'s cache beside the checkpoint; where it is
  missing the script says how to make it), decoded;
- ``train + noise S``: each plus Gaussian noise of S times the latents' own per-dimension
  standard deviation, clipped to [-1, 1] (the bottleneck's tanh range);
- ``midpoints``: the mean of two random training latents;
- each ``--gan``: ``--n`` of its samples (N(0, 1) noise, the paper's, drawn with ``--seed``).

Beside each set's valid share: ``rules_share``, the share whose decoded commands pass the
release's command rules alone (no kernel; :mod:`deepcad_lit.models.validity`), and
``p_rules``, the mean probability that a draw of the decoder's soft rows passes them (what a
GAN's ``validity_weight`` term raises); and the median distance from each latent to its
nearest training latent, over the median nearest-neighbour distance among the training
latents themselves (``nn_ratio``: ~1 for a set that lies on the training latents' own
spacing, >1 off them).

Prints a table and the CPU; the last line is one JSON object: ``sets`` {name: {``valid_share``,
``valid``, ``n``, ``nn_ratio``, ``failures``, ``rules_share``, ``p_rules``}}, ``ae``, ``gans``,
``n``, ``seed``, ``cpu``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch


def nearest(a: torch.Tensor, b: torch.Tensor, skip_self: bool = False) -> torch.Tensor:
    """For each row of ``a``, its distance to the nearest row of ``b`` (itself left out where
    ``skip_self``: ``a`` is ``b``)."""
    d = torch.cdist(a, b, compute_mode="donot_use_mm_for_euclid_dist")   # exact, not via a @ b
    if skip_self:
        d.fill_diagonal_(float("inf"))
    return d.min(dim=1).values


def latent_sets(z_train: torch.Tensor, n: int, noise: list[float], seed: int
                ) -> dict[str, torch.Tensor]:
    """The sets of latents around the training latents (module doc), ``n`` each."""
    g = torch.Generator().manual_seed(seed)
    pick = torch.randperm(len(z_train), generator=g)[:n]
    base = z_train[pick]
    std = z_train.std(dim=0, keepdim=True)
    sets = {"train": base}
    for s in noise:
        sets[f"train + noise {s:g}"] = (base + s * std * torch.randn(base.shape, generator=g)
                                        ).clamp(-1, 1)
    a = torch.randint(len(z_train), (n,), generator=g)
    b = torch.randint(len(z_train), (n,), generator=g)
    sets["midpoints"] = (z_train[a] + z_train[b]) / 2
    return sets


def rule_validity(net, z: torch.Tensor) -> tuple[float, float]:
    """Of ``z``'s decoding by ``net`` (an autoencoder's network), by the release's command
    rules alone (:mod:`deepcad_lit.models.validity`): the mean probability that a draw of
    the soft rows passes them (what ``validity_weight`` trains on), and the share of argmax
    decodings that pass them (the decoded vectors' commands)."""
    from deepcad_lit.models.validity import syntax_valid_probability

    with torch.no_grad():
        logits = net.command_logits(net.decode_hidden(z))
        soft = syntax_valid_probability(torch.softmax(logits, dim=-1))
        hard = torch.nn.functional.one_hot(logits.argmax(-1), logits.shape[-1]).float()
        return float(soft.mean()), float(syntax_valid_probability(hard).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--ae", required=True, help="the autoencoder checkpoint")
    ap.add_argument("--gan", nargs="*", default=[], help="latent GAN checkpoints of that AE")
    ap.add_argument("--n", type=int, default=200, help="latents a set")
    ap.add_argument("--noise", type=float, nargs="*", default=[0.05, 0.1, 0.2, 0.5])
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None, help="build processes (all cores)")
    ns = ap.parse_args()

    from deepcad_lit.cad.workers import summarize
    from deepcad_lit.data.latents import latents_path, read_latents
    from deepcad_lit.lit.frozen import load_frozen_autoencoder
    from deepcad_lit.machine import cpu_name
    from deepcad_lit.tasks.evaluate_gen import sample_generated
    from deepcad_lit.tasks.generate import load_generator

    path = latents_path(ns.ae, "train")
    if not path.is_file():
        sys.exit(f"{path}: no training latents beside the checkpoint; make them with "
                 f"python -m deepcad_lit task=encode ckpt={ns.ae} data.root=<its data>")
    z_train = torch.from_numpy(read_latents(path).z)
    ae = load_frozen_autoencoder(ns.ae, task="latent_validity")
    sets = latent_sets(z_train, ns.n, ns.noise, ns.seed)
    for ckpt in ns.gan:
        gan, _ = load_generator(ckpt, ns.ae)
        parts = Path(ckpt).resolve().parts     # <row>/seed_<S>/train/checkpoints/lgan.ckpt
        name = "GAN " + ("/".join(parts[-5:-3]) if len(parts) > 5 else str(ckpt))
        sets[name] = gan.sample(ns.n, generator=torch.Generator().manual_seed(ns.seed))
    decoded: dict[str, dict[str, np.ndarray]] = {
        name: {f"{k:06d}": v for k, v in enumerate(ae.decode_vectors(z).numpy())}
        for name, z in sets.items()}

    spacing = float(nearest(z_train, z_train, skip_self=True).median())
    out: dict[str, dict] = {}
    print(f"{'set':<34} {'valid':>7} {'nn_ratio':>9} {'rules':>7} {'P_rules':>7}  failures")
    for name, vectors in decoded.items():
        clouds = sample_generated(vectors, list(vectors), "release", n_points=200,
                                  seed=ns.seed, workers=ns.workers)
        s = summarize(clouds)
        ratio = (float(nearest(sets[name], z_train).median()) / spacing
                 if name != "train" else 0.0)
        p_rules, rules_share = rule_validity(ae.net, sets[name])
        out[name] = {"valid_share": s["valid"] / s["models"], "valid": s["valid"],
                     "n": s["models"], "nn_ratio": round(ratio, 3), "failures": s["failures"],
                     "rules_share": rules_share, "p_rules": p_rules}
        print(f"{name:<34} {100 * out[name]['valid_share']:6.1f}% {ratio:9.2f} "
              f"{100 * rules_share:6.1f}% {100 * p_rules:6.1f}%  {s['failures']}", flush=True)
    print(f"CPU: {cpu_name()}; training latents {len(z_train)} of {path}; nearest-neighbour "
          f"spacing {spacing:.3f}")
    print(json.dumps({"sets": out, "ae": ns.ae, "gans": ns.gan, "n": ns.n, "seed": ns.seed,
                      "noise": ns.noise, "spacing": spacing, "n_train": len(z_train),
                      "cpu": cpu_name()}))


if __name__ == "__main__":
    main()

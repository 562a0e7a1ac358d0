"""benchmarks/latent_validity.py: the sets of latents it decodes around the training latents."""

from __future__ import annotations

import torch

from conftest import load_benchmark


def test_the_sets_lie_on_near_and_between_the_training_latents():
    lv = load_benchmark("latent_validity")
    z = torch.rand(50, 8) * 1.6 - 0.8
    sets = lv.latent_sets(z, 20, [0.1, 0.5], seed=3)
    assert list(sets) == ["train", "train + noise 0.1", "train + noise 0.5", "midpoints"]
    assert all(s.shape == (20, 8) for s in sets.values())
    # the training set is training latents; the noisy ones stay in the tanh range and move
    # further with more noise; a seed draws the same sets again
    assert (lv.nearest(sets["train"], z) == 0).all()
    assert all(s.abs().max() <= 1 for s in sets.values())
    near = lv.nearest(sets["train + noise 0.1"], z).median()
    far = lv.nearest(sets["train + noise 0.5"], z).median()
    assert 0 < near < far
    again = lv.latent_sets(z, 20, [0.1, 0.5], seed=3)
    assert all(torch.equal(sets[k], again[k]) for k in sets)
    # nearest with skip_self leaves each row's own zero distance out
    assert (lv.nearest(z, z, skip_self=True) > 0).all()

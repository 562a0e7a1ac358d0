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


def test_rule_validity_of_a_decoder_is_a_probability_and_a_share(tmp_path):
    """On an untrained tiny autoencoder: the soft probability and the argmax share are in
    [0, 1], the share a multiple of 1/n, and the same latents give the same figures."""
    from conftest import tiny_autoencoder_ckpt
    from deepcad_lit.lit.frozen import load_frozen_autoencoder

    lv = load_benchmark("latent_validity")
    net = load_frozen_autoencoder(tiny_autoencoder_ckpt(tmp_path / "ae.ckpt")).net
    z = torch.randn(40, 16, generator=torch.Generator().manual_seed(0))
    p_rules, share = lv.rule_validity(net, z)
    assert 0.0 <= p_rules <= 1.0 and 0.0 <= share <= 1.0
    assert abs(share * 40 - round(share * 40)) < 1e-6
    assert lv.rule_validity(net, z) == (p_rules, share)

"""benchmarks/latent_gan.py: its plain torch loop is the latent GAN module's training step (the
same weights after the same steps, for both GANs), its rates count what they say, and its last
line is the JSON of both rates per GAN."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch
from conftest import load_benchmark

ROOT = Path(__file__).resolve().parents[1]
BENCH = ROOT / "benchmarks" / "latent_gan.py"


def bench():
    return load_benchmark("latent_gan")


def test_rate_counts_from_the_warm_up_to_the_end():
    # (time, iterations done) after each critic step; n_critic 2
    marks = [(0.0, 0), (1.0, 1), (2.0, 1), (3.0, 2), (4.0, 2), (5.0, 3), (7.0, 3)]
    its, steps = bench().rate(marks, warmup=1, iterations=2)
    assert its == pytest.approx(2 / 4) and steps == pytest.approx(4 / 4)


@pytest.mark.parametrize("gan, overrides", [("latent_gan", ()), ("latent_gan_release", ()),
                                             ("latent_gan", ("model.validity_weight=1",))])
def test_the_plain_loop_is_the_modules_training_step(gan, overrides, tmp_path, monkeypatch):
    """From the same weights and the same random stream, 3 iterations (15 critic steps, 3
    generator steps) of the plain loop and of the module under task=train_lgan's Trainer end in
    the same weights, bit for bit: the benchmark compares the same step, the decoded-validity
    term's too (both through one decoder network). (One epoch holds all 15 batches: at an
    epoch's end Lightning's loader draws its next order otherwise.)"""
    import hydra

    monkeypatch.chdir(tmp_path)                  # the benchmark's compose changes directory
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        b = bench()
        cfg = b.gan_config(gan, tmp_path / "cfg", overrides)
        torch.manual_seed(0)
        initial = hydra.utils.instantiate(cfg.model, ae_ckpt="", ae_sha256="").state_dict()
        net = b.decoder_net() if overrides else None
        z = torch.tanh(torch.randn(15 * int(cfg.lgan_batch_size), b.D_Z,
                                   generator=torch.Generator().manual_seed(0)))
        plain = b.fresh_module(cfg, initial)
        torch.manual_seed(7)
        plain_marks = b.plain_loop(plain.generator, plain.critic, plain.hparams, z,
                                   int(cfg.lgan_batch_size), 0, 1, 2, net)
        module = b.fresh_module(cfg, initial, net)
        torch.manual_seed(7)
        module_marks = b.module_fit(b.gan_config(gan, tmp_path / "fit", overrides), module, z,
                                    0, 1, 2)
    finally:
        torch.set_num_threads(threads)
    assert [it for _, it in plain_marks] == [it for _, it in module_marks]
    assert plain_marks[-1][1] == 3 and len(plain_marks) == 15
    assert int(module.iterations_done) == 3 and int(module.critic_steps) == 15
    assert module.hparams.validity_weight == (1.0 if overrides else 0.0)
    for name, net in (("generator", plain.generator), ("critic", plain.critic)):
        trained = getattr(module, name).state_dict()
        still = []
        for key, value in net.state_dict().items():
            assert torch.equal(value, trained[key]), f"{name}.{key}"
            if torch.equal(value, initial[f"{name}.{key}"]):
                still.append(key)
        # every tensor trained, but the critic's output bias: E[D(fake)] - E[D(real)] and the
        # penalty (a gradient in x) do not depend on it
        assert still == (["net.6.bias"] if name == "critic" and gan.endswith("release")
                         else ["net.8.bias"] if name == "critic" else []), (name, still)


def test_the_validity_term_changes_the_generators_step(tmp_path, monkeypatch):
    """The plain loop's generator step with the term is not the one without it (the test above
    would pass with a term that did nothing on both sides)."""
    import hydra

    monkeypatch.chdir(tmp_path)
    b = bench()
    generators = []
    for overrides in ((), ("model.validity_weight=1",)):
        cfg = b.gan_config("latent_gan", tmp_path / "cfg", overrides)
        torch.manual_seed(0)
        initial = hydra.utils.instantiate(cfg.model, ae_ckpt="", ae_sha256="").state_dict()
        z = torch.tanh(torch.randn(5 * int(cfg.lgan_batch_size), b.D_Z,
                                   generator=torch.Generator().manual_seed(0)))
        gan = b.fresh_module(cfg, initial)
        torch.manual_seed(0)                     # the same decoder weights both times
        net = b.decoder_net() if overrides else None
        torch.manual_seed(7)
        b.plain_loop(gan.generator, gan.critic, gan.hparams, z, int(cfg.lgan_batch_size), 0,
                     1, 0, net)
        generators.append(gan.generator.state_dict())
    same = all(torch.equal(v, generators[1][k]) for k, v in generators[0].items())
    assert not same


def test_overrides_after_the_gans_are_overrides(monkeypatch):
    """``--gans latent_gan lgan_batch_size=64``: argparse hands both to --gans; the one with
    "=" is an override, as it would be before --gans."""
    seen = {}
    b = bench()
    monkeypatch.setattr(b, "measure", lambda name, ns, z, work: seen.setdefault(
        "call", (name, ns.overrides)) and {"module_its": 1.0, "plain_its": 1.0, "ratio": 1.0,
                                           "module_critic_steps_per_s": 5.0,
                                           "plain_critic_steps_per_s": 5.0})
    monkeypatch.setattr(sys, "argv", ["latent_gan.py", "--threads", "1", "--latents", "8",
                                      "--gans", "latent_gan", "lgan_batch_size=64",
                                      "model.validity_weight=1"])
    threads = torch.get_num_threads()
    try:
        b.main()
    finally:
        torch.set_num_threads(threads)                  # main() set the benchmark's
    assert seen["call"] == ("latent_gan", ("lgan_batch_size=64", "model.validity_weight=1"))
    monkeypatch.setattr(sys, "argv", ["latent_gan.py", "--gans", "lgan_batch_size=64"])
    with pytest.raises(SystemExit):
        b.main()


def test_the_benchmark_ends_with_one_json_line(tmp_path):
    proc = subprocess.run([sys.executable, str(BENCH), "--iterations", "1", "--warmup", "1",
                           "--repeats", "1", "--latents", "600", "--threads", "1",
                           "--gans", "latent_gan_release"],
                          cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    r = out["gans"]["latent_gan_release"]
    assert set(out["gans"]) == {"latent_gan_release"} and out["threads"] == 1 and out["cpu"]
    assert r["module_its"] > 0 and r["plain_its"] > 0 and r["n_critic"] == 5
    assert r["ratio"] == pytest.approx(r["module_its"] / r["plain_its"], abs=2e-3)
    assert out["min_ratio"] == r["ratio"]
    assert len(r["module_rounds"]) == len(r["plain_rounds"]) == 1
    assert r["module_critic_steps_per_s"] == pytest.approx(5 * r["module_its"], rel=0.25)
    assert "| latent_gan_release |" in proc.stdout and "cpu:" in proc.stdout

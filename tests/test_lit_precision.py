"""trainer.precision=auto (deepcad_lit.lit.precision)."""

from __future__ import annotations

from omegaconf import OmegaConf

from deepcad_lit.lit import precision


def test_explicit_values_pass_through():
    assert precision.resolve("32-true") == ("32-true", "as configured")
    assert precision.resolve("bf16-mixed", "gpu")[0] == "bf16-mixed"


def test_auto_on_a_cpu_without_bf16_units_is_fp32(monkeypatch):
    monkeypatch.setattr(precision, "cpu_bf16_units", lambda: None)
    chosen, why = precision.resolve("auto", "cpu")
    assert chosen == "32-true" and "no native bf16" in why


def test_auto_with_units_follows_the_probe(monkeypatch):
    monkeypatch.setattr(precision, "cpu_bf16_units", lambda: "AMX")
    monkeypatch.setattr(precision, "bf16_speedup", lambda: 3.5)
    assert precision.resolve("auto", "cpu")[0] == "bf16-mixed"
    monkeypatch.setattr(precision, "bf16_speedup", lambda: 1.3)
    chosen, why = precision.resolve("auto", "cpu")
    assert chosen == "32-true" and "x1.30" in why


def test_a_job_may_keep_fp32(monkeypatch):
    monkeypatch.setattr(precision, "cpu_bf16_units", lambda: "AMX")
    monkeypatch.setattr(precision, "bf16_speedup", lambda: 3.5)
    assert precision.resolve("auto", "cpu", allow_bf16=False)[0] == "32-true"


def test_apply_sets_the_trainer_config_and_logs(monkeypatch, caplog):
    monkeypatch.setattr(precision, "cpu_bf16_units", lambda: None)
    cfg = OmegaConf.create({"accelerator": "cpu", "precision": "auto"})
    OmegaConf.set_struct(cfg, True)
    with caplog.at_level("INFO", logger="deepcad_lit.lit.precision"):
        assert precision.apply(cfg) == "32-true"
    assert cfg.precision == "32-true"
    assert "precision: 32-true" in caplog.text


def test_the_probe_measures_something():
    assert precision.bf16_speedup() > 0

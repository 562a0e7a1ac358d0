"""trainer.precision=auto (deepcad_lit.lit.precision)."""

from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from deepcad_lit.lit import precision


@pytest.fixture(autouse=True)
def probe_as_the_machine_is(monkeypatch):
    """These tests set what the CPU has themselves: a DEEPCAD_BF16 of the test run's
    environment (the forced runs) must not decide them."""
    monkeypatch.delenv("DEEPCAD_BF16", raising=False)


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


def test_the_environment_forces_either_path(monkeypatch):
    """DEEPCAD_BF16 makes one machine take the other kind of CPU's path: force is bf16 even
    without units (emulated), off is fp32 even with fast ones; a job that keeps fp32 keeps it."""
    monkeypatch.setattr(precision, "cpu_bf16_units", lambda: None)
    monkeypatch.setenv("DEEPCAD_BF16", "force")
    chosen, why = precision.resolve("auto", "cpu")
    assert chosen == "bf16-mixed" and "emulated" in why
    assert precision.resolve("auto", "cpu", allow_bf16=False)[0] == "32-true"
    assert precision.resolve("32-true", "cpu")[0] == "32-true"          # explicit wins
    monkeypatch.setattr(precision, "cpu_bf16_units", lambda: "AMX")
    monkeypatch.setattr(precision, "bf16_speedup", lambda: 3.5)
    monkeypatch.setenv("DEEPCAD_BF16", "off")
    assert precision.resolve("auto", "cpu") == ("32-true", "auto: DEEPCAD_BF16=off")
    monkeypatch.setenv("DEEPCAD_BF16", "sometimes")
    with pytest.raises(ValueError, match="DEEPCAD_BF16='sometimes'"):
        precision.resolve("auto", "cpu")

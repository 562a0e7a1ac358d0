"""task=collect's per-method table (table_seeds.md): the median and range over a method's
runs, its failed runs counted and kept out of the figures, the paper's line after it."""

from __future__ import annotations

from deepcad_lit.tasks import collect


def _row(method, status="ok", **values):
    row = {"method": method, **{k: None for k in collect.VALUES}, "protocol": "release",
           "status": status, "reason": None, "run": f"/runs/{method}/{len(values)}"}
    row.update(values)
    return row


def test_by_method_gives_median_min_max_over_the_ok_runs():
    rows = [_row("Ours", acc_cmd=0.90, acc_param=0.80, cd_median_x1e3=4.0),
            _row("Ours", acc_cmd=0.94, acc_param=0.70, cd_median_x1e3=2.0),
            _row("Ours", acc_cmd=0.92, acc_param=0.75, cd_median_x1e3=None),
            _row("Alt-Rel", status="failed", acc_cmd=0.1),
            _row("Alt-Rel", acc_cmd=0.85)]
    ours, rel = collect.by_method(rows)
    assert (ours["method"], ours["runs"], ours["failed"]) == ("Ours", 3, 0)
    assert ours["acc_cmd"] == (0.92, 0.90, 0.94)
    assert ours["acc_param"] == (0.75, 0.70, 0.80)
    assert ours["cd_median_x1e3"] == (3.0, 2.0, 4.0)       # the run without a CD left out
    assert ours["invalid_ratio"] is None
    assert (rel["runs"], rel["failed"], rel["acc_cmd"]) == (1, 1, (0.85, 0.85, 0.85))

    lines = collect.seeds_markdown([ours, rel]).splitlines()
    assert lines[0] == collect.SEEDS_HEADER
    assert lines[2] == ("| Ours (release protocol) | 3 | 92.00 (90.00-94.00) | "
                        "75.00 (70.00-80.00) | 3.000 (2.000-4.000) | - | - | - |")
    assert lines[3] == "| Ours (paper) | | 99.36 | 97.47 | 0.787 | 3.30 | - | - |"
    assert lines[4] == "| Alt-Rel (release protocol) | 1 (1 failed) | 85.00 | - | - | - | - | - |"
    assert lines[5].startswith("| Alt-Rel (paper) |")
    assert all(len(line.split("|")) == 10 for line in lines)


def test_a_methods_several_runs_are_named_by_their_seed(tmp_path):
    """Two runs of one method: each row of table.md names its seed (a failed one too, from
    its job's config); a method with one run keeps its plain name."""
    import json

    import yaml

    def job(name, method, seed, metrics=True):
        folder = tmp_path / name
        (folder / ".hydra").mkdir(parents=True)
        (folder / ".hydra" / "config.yaml").write_text(yaml.safe_dump(
            {"task_name": "equal_budget", "method": method, "seed": seed}))
        if metrics:
            (folder / "metrics.json").write_text(json.dumps(
                {"method": method, "seed": seed, "metrics": {"test/acc_cmd": 0.9,
                                                             "test/acc_param": 0.8}}))

    job("9", "Ours", 0)
    job("10", "Ours", 1, metrics=False)     # killed; "10" sorts before "9" as text, not by seed
    job("2", "Alt-Rel", 0)
    result = collect.collect(tmp_path, tmp_path / "out")
    names = [line.split("|")[1].strip() for line in result["markdown"].splitlines()[2:]]
    assert names[0] == "Ours, seed 0"
    assert names[1].startswith("Ours, seed 1 (failed: no metrics.json")
    assert names[2:] == ["Ours (paper)", "Alt-Rel", "Alt-Rel (paper)"]
    assert [r["seed"] for r in result["rows"]] == [0, 1, 0]
    assert (tmp_path / "out" / "table_seeds.md").read_text().splitlines()[2].startswith(
        "| Ours | 1 (1 failed) | 90.00 |")

"""recipe_study.py: the table from the runs' metrics.csv, skip / resume decisions, and recipes that
train.py's configurator accepts."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import recipe_study
import train
from configurator import configure


def _write_run(run: Path, rows: list[tuple[float, float]], samples_per_s: float = 100.0) -> None:
    """A metrics.csv with (wall_s, score) epochs, the other metrics derived from the score."""
    run.mkdir(parents=True)
    with (run / "metrics.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["epoch", "lr", "wall_s", "samples_per_s", "f1_classif", "f1_seg",
                                          "size_mae_m", "eg_mean_deg", "score", "best"])
        w.writeheader()
        for i, (wall, score) in enumerate(rows, 1):
            w.writerow({"epoch": i, "lr": 1e-3, "wall_s": wall, "samples_per_s": samples_per_s,
                        "f1_classif": 100 * score, "f1_seg": 90 * score, "size_mae_m": 1 - score,
                        "eg_mean_deg": 50 * (1 - score), "score": score, "best": True})
    (run / "train_info.json").write_text(json.dumps({"state": {"wall_s": rows[-1][0]}}))


def test_the_table_reports_the_last_epoch_by_each_time_and_the_best_recipe(tmp_path):
    # fast: epochs every 4 min; slow: a first epoch at 7 min, a better last one at 19.5 min
    _write_run(tmp_path / "fast", [(240, 0.30), (480, 0.40), (720, 0.45), (960, 0.50), (1200, 0.52), (1260, 0.9)])
    _write_run(tmp_path / "slow", [(420, 0.20), (1170, 0.60)], samples_per_s=50.0)
    table = recipe_study.write_tables(tmp_path, ["fast", "slow", "never_ran"], minutes=20)
    fast, slow, never = table
    assert [fast[f"score@{t}"] for t in (5, 10, 15, 20)] == [0.30, 0.40, 0.45, 0.52]  # 1260 s is past the budget
    assert fast["epochs"] == 5 and fast["best_score"] == 0.52 and fast["best_epoch"] == 5
    assert math.isnan(slow["score@5"]) and slow["score@10"] == 0.20 and slow["score@20"] == 0.60
    assert slow["f1_classif@20"] == 60.0 and slow["size_mae_m@20"] == 0.4 and slow["samples_per_s"] == 50.0
    assert never["epochs"] == 0 and math.isnan(never["score@20"])
    md = (tmp_path / "table.md").read_text()
    assert "| **slow** |" in md and "(best validation score within 20 min): **slow**." in md
    assert "| never_ran | – | – | – | – |" in md
    with (tmp_path / "table.csv").open() as f:
        assert [r["recipe"] for r in csv.DictReader(f)] == ["fast", "slow", "never_ran"]
    # a longer budget adds its own column after 5..20 min
    assert recipe_study.checkpoints(30) == [5, 10, 15, 20, 30] and recipe_study.checkpoints(12) == [5, 10, 12]


def test_runs_at_the_budget_are_skipped_and_stopped_ones_resume(tmp_path, capsys):
    _write_run(tmp_path / "current", [(300, 0.3), (1210, 0.5)])
    _write_run(tmp_path / "online", [(300, 0.3)])
    (tmp_path / "online" / "ckpt.pt").touch()
    assert recipe_study.main(["--out", str(tmp_path), "--only", "current,online,bf16_cpu", "--dry-run",
                              "--set", "num_threads=1"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "current: done (20 min reached), skipped"
    assert lines[1].startswith("online: ") and "--init_from=resume" in lines[1] and "--num_threads=1" in lines[1]
    assert lines[2].startswith("bf16_cpu: ") and "--init_from" not in lines[2] and "--amp_cpu=True" in lines[2]
    assert not (tmp_path / "table.md").exists(), "a dry run writes nothing"


def test_every_recipe_is_a_valid_train_py_command(tmp_path):
    for study, (recipes, base, _) in recipe_study.STUDIES.items():
        for name, overrides in recipes.items():
            cmd = recipe_study.command(str(base), overrides, tmp_path / name, 20)
            cfg = dict(train.DEFAULTS)
            configure(cfg, cmd[2:])
            train.check_config(cfg)
            assert cfg["max_minutes"] == 20.0 and cfg["out_dir"] == str(tmp_path / name), (study, name)
            assert all(cfg[k] == v for k, v in overrides.items()), (study, name)


def test_the_next_phase_study_starts_both_runs_from_the_campaign(tmp_path, capsys):
    assert recipe_study.main(["--study", "next_phase", "--out", str(tmp_path), "--dry-run"]) == 0
    lines = dict(line.split(": ", 1) for line in capsys.readouterr().out.splitlines())
    assert set(lines) == {"l3_restart", "l6_grown"}
    for cmd in lines.values():
        assert "config/campaign.py" in cmd and "--init_from=finetune" in cmd
        assert "--init_ckpt=campaign/run/best.pt" in cmd and "--learning_rate=0.0003" in cmd
    assert "--grow_layers=6" in lines["l6_grown"] and "grow_layers" not in lines["l3_restart"]

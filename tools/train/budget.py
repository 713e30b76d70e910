"""Runs trained to a wall-clock budget (recipe_study.py, tables.py): the command line that trains a
run to its budget, resuming a stopped one, and whether a run has reached it. Both training scripts
(train.py, train_images.py) take the same budget keys and write the same train_info.json."""

from __future__ import annotations

import json
import sys
from pathlib import Path

KIT = Path(__file__).resolve().parent
# The budget alone ends every run: no epoch cap, no early stop.
COMMON = dict(max_epochs=1_000_000, early_stop_patience=1_000_000, progress=False)


def command(configs: list[str], overrides: dict, run: Path, minutes: float, script: str = "train.py") -> list[str]:
    """The command line that trains `run` with `script` (a file of the kit) for `minutes`: the config
    files in order, then the overrides, resuming when the run has a checkpoint."""
    args = {**COMMON, **overrides, "out_dir": str(run), "max_minutes": float(minutes)}
    if (run / "ckpt.pt").exists():
        args["init_from"] = "resume"
    return [sys.executable, str(KIT / script), *configs, *(f"--{k}={v}" for k, v in args.items())]


def reached(run: Path, minutes: float) -> bool:
    """Whether the run's last saved epoch ended at or past the budget."""
    info = run / "train_info.json"
    return info.exists() and json.loads(info.read_text())["state"]["wall_s"] >= 60 * minutes

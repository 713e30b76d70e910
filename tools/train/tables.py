"""The paper's comparison and ablation tables, reproduced: every row trained for the same wall-clock
budget, measured on the test set, and written beside the paper's numbers.

    cd tools/train
    ../../.venv/bin/python tables.py --dry-run                      # what would run, runs nothing
    ../../.venv/bin/python tables.py                                # every row, 10 min each
    ../../.venv/bin/python tables.py --only lstm,resnet32 --minutes 30 --set num_threads=2

Rows (ROWS) are config/tables/NAME.py over config/tables/base.py (--base): the Transformer (which is
also the Default column of both ablations), the LSTM, ResNet32 and ViT on estimated-normal images
(and on ground-truth-normal ones, the paper's other rendering), the 6 other input sets and the 4
other head sets. Each trains in OUT/NAME (default tools/train/tables_runs/NAME: committed, but for
the checkpoints) with train.py or train_images.py (budget.py: max_minutes, no epoch cap, no early
stop); its best.pt is then measured on --test
(default data/test, written by `target/release/swarmsign dataset --config configs/dataset/test.toml
--out data/test`) into OUT/NAME/eval_test.json (evaluate.py, or train_images.evaluate for the image
rows). A row that reached the budget is not trained again and a stopped one resumes (where its
ckpt.pt is); a measurement newer than its best.pt, or committed without it, is kept. After every row --md (default models/tables.md) is rewritten from
the measurements: the paper's three tables, each cell ours (paper), each column citing its files.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import budget
import evaluate
import train
import train_images
from budget import KIT, reached
from paths import REPO, repo_path

CONFIGS = KIT / "config" / "tables"
# Committed, so the rows carry over sessions: each row's metrics.csv, train_info.json and
# eval_test.json; its checkpoints stay on the machine that trained it (tables_runs/.gitignore).
RUNS = KIT / "tables_runs"
DECODER, IMAGES = "train.py", "train_images.py"
SCRIPTS = {DECODER: train.DEFAULTS, IMAGES: train_images.DEFAULTS}  # the keys each script takes
ROWS = {  # run order: the Transformer first, it serves all three tables
    "transformer": DECODER, "lstm": DECODER,
    "resnet32": IMAGES, "vit": IMAGES, "resnet32_gt": IMAGES, "vit_gt": IMAGES,
    "inputs_pos": DECODER, "inputs_relpos": DECODER, "inputs_orient": DECODER,
    "inputs_pos_relpos": DECODER, "inputs_pos_orient": DECODER, "inputs_relpos_orient": DECODER,
    "heads_classif": DECODER, "heads_classif_seg": DECODER, "heads_classif_size": DECODER,
    "heads_classif_normal": DECODER,
}
METRICS = ("f1_classif", "f1_seg", "size_mae_m", "size_mse_m2", "eg_mean_deg", "eg_median_deg", "acc_10deg",
           "acc_30deg")
DIGITS = {"size_mae_m": 4, "size_mse_m2": 4, "acc_10deg": 1, "acc_30deg": 1}  # others: 2
X = None  # the paper prints X: the column has no such output


@dataclass(frozen=True)
class Column:
    label: str      # the paper's column heading
    row: str        # the run that fills it (ROWS)
    paper: tuple    # the paper's values in METRICS order


@dataclass(frozen=True)
class Table:
    title: str      # the paper's caption
    label: str      # its LaTeX label
    columns: tuple
    note: str = ""


TRANSFORMER = (91.13, 94.16, 0.057, 0.0061, 13.39, 5.99, 69.7, 90.9)
IMAGE_PAPER = (73.79, X, X, X, 25.23, 11.75, 39.2, 66.6)
VIT_PAPER = (73.94, X, X, X, 25.23, 11.75, 39.2, 66.6)
TABLES = (
    Table("Performance of the Transformer, LSTM-based approaches and the baselines",
          "tab: Transformer vs LSTM vs ResNet vs ViT on the test", (
              Column("Transformer", "transformer", TRANSFORMER),
              Column("LSTM", "lstm", (92.93, 78.44, 0.0572, 0.006, 13.44, 6.34, 69.8, 91.2)),
              Column("ResNet", "resnet32", IMAGE_PAPER),
              Column("ViT", "vit", VIT_PAPER),
              Column("ResNet, gt-normal images", "resnet32_gt", IMAGE_PAPER),
              Column("ViT, gt-normal images", "vit_gt", VIT_PAPER)),
          "The paper renders its images on the true or the estimated normal's plane and does not say which "
          "its table shows: the ResNet and ViT columns (estimated, PCA) and the gt-normal ones (true) "
          "carry the same paper numbers."),
    Table("Ablation on the 3DTrajDecoder's possible inputs", "tab: comparaison inputs on the test set", (
        Column("Default (3 inputs)", "transformer", TRANSFORMER),
        Column("Pos", "inputs_pos", (71.69, 75.16, 0.076, 0.0116, 24.32, 12.77, 39.3, 77.3)),
        Column("RelPos", "inputs_relpos", (80.14, 83.12, 0.0625, 0.008, 20.02, 9.87, 50.6, 83.1)),
        Column("Orient", "inputs_orient", (69.23, 73.54, 0.1196, 0.0282, 57.34, 53.95, 3.0, 21.7)),
        Column("Pos + RelPos", "inputs_pos_relpos", (89.02, 92.12, 0.0599, 0.0068, 14.02, 6.0, 70.6, 90.0)),
        Column("Pos + Orient", "inputs_pos_orient", (88.33, 91.15, 0.0767, 0.0109, 23.63, 12.07, 41.9, 78.9)),
        Column("RelPos + Orient", "inputs_relpos_orient", (93.55, 96.61, 0.0581, 0.0061, 10.95, 4.88, 77.6, 92.9)))),
    Table("Ablation on the Transformer heads", "tab: head activation on test", (
        Column("Default (all heads)", "transformer", (91.13, 94.16, 0.057, 0.006, 13.39, 5.99, 69.7, 90.9)),
        Column("Classif", "heads_classif", (91.79, X, X, X, X, X, X, X)),
        Column("Classif + Seg", "heads_classif_seg", (92.12, 95.57, X, X, X, X, X, X)),
        Column("Classif + Size", "heads_classif_size", (91.49, X, 0.044, 0.004, X, X, X, X)),
        Column("Classif + Normal", "heads_classif_normal", (88.42, X, X, X, 14.25, 6.39, 68.4, 89.7)))),
)


# ------------------------------------------------------------------------------------------ running

def launch(cmd: list[str]) -> int:
    """Runs one training command in the kit's folder (relative config paths are the kit's)."""
    return subprocess.run(cmd, cwd=KIT).returncode


def overrides_for(script: str, shared: dict) -> dict:
    """The --set overrides that `script` takes."""
    return {k: v for k, v in shared.items() if k in SCRIPTS[script]}


def measured(run: Path) -> bool:
    """Whether the run's eval_test.json is newer than its best.pt. A measured row whose checkpoints
    stayed on another machine (they are not committed, its measurement is) counts as measured."""
    report, ckpt = run / "eval_test.json", run / "best.pt"
    return report.exists() and (not ckpt.exists() or report.stat().st_mtime >= ckpt.stat().st_mtime)


def measure(name: str, run: Path, test: Path) -> None:
    """The row's best.pt on the test folder -> run/eval_test.json (and eval_test.md for the decoders)."""
    ckpt = run / "best.pt"
    if ROWS[name] == IMAGES:
        report = train_images.evaluate(ckpt, test)
    else:
        report = evaluate.evaluate(str(ckpt), str(test))
        (run / "eval_test.md").write_text(evaluate.markdown(report))
    (run / "eval_test.json").write_text(json.dumps(report, indent=2))


# ------------------------------------------------------------------------------------------- tables

def read_json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.exists() else None


def ours(report: dict | None, key: str) -> float | None:
    """A row's measured value: the decoders' metrics; for the image rows the class metrics and the
    normal metrics of the PCA baseline (train_images.evaluate)."""
    if report is None:
        return None
    return {**report.get("pca_normal", {}), **report["metrics"]}.get(key)


def fmt(v, key: str) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "–"
    return f"{v:.{DIGITS.get(key, 2)}f}"


def cell(report: dict | None, key: str, paper) -> str:
    if paper is X:
        return "X"  # the row trains no such output (a head off), or has none (the image models)
    return f"{fmt(ours(report, key), key)} ({paper:g})"


def last_epoch_speed(run: Path) -> float | None:
    """The training samples/s of the run's last epoch, from the metrics.csv both scripts write (the image
    rows' train_info.json does not carry it)."""
    path = run / "metrics.csv"
    if not path.exists():
        return None
    with path.open(newline="") as f:
        rows = list(csv.DictReader(f))
    return float(rows[-1]["samples_per_s"]) if rows else None


def provenance(run: Path, info: dict | None, minutes: float) -> str:
    """Where a column's numbers come from: its measurement and its training record."""
    if info is None:
        return f"`{repo_path(run)}`: not trained yet"
    s = info["state"]
    short = "" if s["wall_s"] >= 60 * minutes else f", short of the {minutes:g} min budget"
    last = last_epoch_speed(run)
    speed = f", {last:.0f} samples/s in its last epoch" if last is not None else ""
    return (f"`{repo_path(run / 'eval_test.json')}`: best.pt of epoch {s['best_epoch']} of {s['epoch']}, "
            f"{s['wall_s'] / 60:.1f} min of training{short}{speed} on {info['hardware']} "
            "(`metrics.csv`, `train_info.json` beside it)")


def markdown(out: Path, minutes: float, base: Path) -> str:
    reports = {n: read_json(out / n / "eval_test.json") for n in ROWS}
    infos = {n: read_json(out / n / "train_info.json") for n in ROWS}
    hw = sorted({f"{i['hardware']}, torch {i['torch']}" for i in infos.values() if i})
    first = next((r for r in reports.values() if r), None)
    test = (f"`{first['data']}` ({first['dataset']['name']}, seed {first['dataset']['seed']}, "
            f"{first['dataset']['samples']} windows)" if first else "the test set (no row measured yet)")
    lines = ["# The paper's tables, reproduced", "",
             f"Budget: **{minutes:g} min of wall clock per row** (`tools/train/tables.py --minutes {minutes:g}`: "
             f"`max_minutes`, no epoch cap, no early stop; `{repo_path(base)}` under each row's "
             f"`tools/train/config/tables/ROW.py`: one recipe for every row, the paper's: Adam, ReduceLROnPlateau "
             "on the validation score, fixed training shards; not the campaign's AdamW, cosine and fresh data, "
             "which are planned for its 280 epochs), "
             f"on {'; '.join(hw) or 'no hardware yet'}: an equal wall clock "
             "is an equal budget on one machine only, so each row's source line says where it trained and how "
             "fast (machines here differ: some lack bf16). Each row's best.pt "
             f"(best validation score over the heads the row trains; F1 classif for the image rows) measured on {test}.", "",
             "Each cell: ours (paper). X: the column has no such output (a head not trained; the image models "
             "predict only the class). The image columns' normal rows hold the PCA normal of the whole window "
             "(plane.py), as the paper's image columns give its PCA baseline. Definitions: `tools/train/metrics.py`."]
    for table in TABLES:
        lines += ["", f"## {table.title}", "", f"The paper's table `{table.label}`. {table.note}".rstrip(), "",
                  "| On test | " + " | ".join(c.label for c in table.columns) + " |",
                  "| --- |" + " ---: |" * len(table.columns)]
        for i, key in enumerate(METRICS):
            lines.append(f"| {evaluate.LABELS[key]} | "
                         + " | ".join(cell(reports[c.row], key, c.paper[i]) for c in table.columns) + " |")
        lines += ["", "Sources:", ""]
        lines += [f"- {c.label}: {provenance(out / c.row, infos[c.row], minutes)}" for c in table.columns]
    return "\n".join(lines) + "\n"


def write_markdown(out: Path, md: Path, minutes: float, base: Path) -> None:
    md.parent.mkdir(parents=True, exist_ok=True)
    md.write_text(markdown(out, minutes, base))


# -------------------------------------------------------------------------------------------- main

def parse_sets(items: list[str]) -> dict:
    shared = dict(kv.split("=", 1) for kv in items)
    unknown = [k for k in shared if not any(k in keys for keys in SCRIPTS.values())]
    if unknown:
        raise ValueError(f"--set keys {unknown} are known to neither {DECODER} nor {IMAGES}")
    return shared


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="wall-clock budget of every row")
    ap.add_argument("--only", default="", help="comma-separated row names (default: all)")
    ap.add_argument("--base", default=str(CONFIGS / "base.py"), help="the config under every row's")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="an override for every row whose script has the key (repeatable; paths relative to "
                         "tools/train), e.g. num_threads=2 or image_size=32")
    ap.add_argument("--out", default=str(RUNS), help="the runs' folder")
    ap.add_argument("--test", default=str(REPO / "data" / "test"), help="the test set folder")
    ap.add_argument("--md", default=str(REPO / "models" / "tables.md"), help="the tables to write")
    ap.add_argument("--dry-run", action="store_true", help="print what would run, run nothing")
    a = ap.parse_args(argv)
    names = [n.strip() for n in a.only.split(",") if n.strip()] or list(ROWS)
    unknown = [n for n in names if n not in ROWS]
    if unknown:
        ap.error(f"unknown rows {unknown}; known: {', '.join(ROWS)}")
    try:
        shared = parse_sets(a.set)
    except ValueError as e:
        ap.error(str(e))
    out, test, md, base = Path(a.out).resolve(), Path(a.test).resolve(), Path(a.md).resolve(), Path(a.base).resolve()
    if not a.dry_run and not (test / "manifest.json").exists():
        print(f"no test set at {test}: from the repository root, `target/release/swarmsign dataset "
              f"--config configs/dataset/test.toml --out {repo_path(test)}`")
        return 2
    failed = []
    for name in names:
        run, script = out / name, ROWS[name]
        if reached(run, a.minutes):
            print(f"{name}: trained ({a.minutes:g} min reached), skipped")
        else:
            cmd = budget.command([str(base), str(CONFIGS / f"{name}.py")], overrides_for(script, shared), run,
                                 a.minutes, script)
            print(f"{name}: {' '.join(cmd)}", flush=True)
            if not a.dry_run and launch(cmd):
                failed.append(name)
                continue
        if measured(run):
            print(f"{name}: measured, kept")
        elif a.dry_run:
            print(f"{name}: measure best.pt on {test} -> {run / 'eval_test.json'}")
        else:
            measure(name, run, test)
            write_markdown(out, md, a.minutes, base)  # after every row: a long run shows what it has so far
    if not a.dry_run:
        write_markdown(out, md, a.minutes, base)
        print(f"wrote {md}")
    if failed:
        print(f"failed: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

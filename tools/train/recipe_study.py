"""Fixed-budget recipe study: named recipes (overrides of one base config), each trained for the
same minutes of wall clock and validated on the same set, then compared in one table.

    cd tools/train
    ../../.venv/bin/python recipe_study.py --dry-run                   # what would run
    ../../.venv/bin/python recipe_study.py                             # every recipe, 20 min each
    ../../.venv/bin/python recipe_study.py --only current,online --minutes 10
    ../../.venv/bin/python recipe_study.py --study next_phase --minutes 20   # the campaign's next phase

Each recipe trains in OUT/NAME (default out/recipe_study/NAME) with train.py. A run that reached
the budget is skipped, a stopped one resumes from its ckpt.pt, so the study can be stopped and
started again (and a longer --minutes goes on with the runs it has). After each recipe, OUT/table.md
and OUT/table.csv are rewritten from the runs' metrics.csv: per recipe the validation metrics of the
last epoch that ended by 5, 10, 15, 20 minutes and by the budget (what the run had at that time,
not an interpolation), the epochs and the mean training samples/s up to the budget, the best score
within the budget (best.pt, the epoch export.py ships) and the recipe with the highest one. No
plot: matplotlib is not in the environment (tools/requirements.txt); table.csv holds the numbers.
"""

from __future__ import annotations

import argparse
import csv
import math
import subprocess
import sys
from pathlib import Path

import budget
from budget import KIT, reached
from paths import REPO

# What the recipes change; everything else is the base config (default: config/default_cpu.py).
ONLINE = dict(online_config=str(REPO / "configs" / "dataset" / "train.toml"), online_samples=30000)
# LayerNorm before each sub-layer (the kit's layers already are: stated so the recipe reads whole), AdamW,
# warm-up and cosine decay with a higher peak, clipped gradients, smoothed class and segmentation targets.
IMPROVED = dict(norm_first=True, optimizer="adamw", weight_decay=0.05, schedule="cosine", warmup_steps=200,
                learning_rate=2e-3, grad_clip=1.0, label_smoothing=0.1)
RECIPES = {
    "current": {},                                            # config/default_cpu.py as shipped
    "online": ONLINE,                                         # a fresh set every epoch
    "preln_cosine_adamw": IMPROVED,
    "online_preln_cosine_adamw": {**ONLINE, **IMPROVED},
    "d96_l4": {**IMPROVED, "d_model": 96, "n_head": 6, "n_layer": 4, "d_ff": 384, "d_head": 96},
    "d128_l4": {**IMPROVED, "d_model": 128, "n_head": 8, "n_layer": 4, "d_ff": 512, "d_head": 128},
    "bf16_cpu": {"amp_cpu": True},                            # bf16 autocast on this CPU (AMX): its gain
    "headweights": {**IMPROVED, "w_seg": 0.5, "w_size": 2.0, "w_normal": 2.0},
}
# After the campaign's first schedule (issue 13): what more training buys the 3-layer model, and a
# deeper one grown from it (grow.py). Both start from the campaign's best checkpoint with a fresh
# AdamW, the warm-up and a cosine fitted to the budget, at a restart peak below the first one's 1e-3,
# on online sets the first phase never drew (its seeds ran from 1,000,000 up, two per epoch).
RESTART = dict(init_from="finetune", init_ckpt="campaign/run/best.pt", learning_rate=3e-4,
               online_seed_base=2_000_000)
NEXT_PHASE = {
    "l3_restart": RESTART,                                    # the same 3 layers, trained on
    "l6_grown": {**RESTART, "grow_layers": 6},                # 3 identity layers appended, trained on
}
# study name -> its recipes, the config they override, the default output folder
STUDIES = {
    "recipes": (RECIPES, KIT / "config" / "default_cpu.py", REPO / "out" / "recipe_study"),
    "next_phase": (NEXT_PHASE, KIT / "config" / "campaign.py", REPO / "out" / "next_phase_study"),
}
TIMES = (5, 10, 15, 20)
METRICS = ("score", "f1_classif", "f1_seg", "size_mae_m", "eg_mean_deg")
LABELS = {"score": "score", "f1_classif": "F1 classif %", "f1_seg": "F1 seg %", "size_mae_m": "size MAE m",
          "eg_mean_deg": "mean E_G °"}


# ------------------------------------------------------------------------------------------ running

def command(base: str, overrides: dict, run: Path, minutes: float) -> list[str]:
    """train.py's command line for one recipe (resuming when the run has a checkpoint)."""
    return budget.command([base], overrides, run, minutes)


# ------------------------------------------------------------------------------------------- table

def read_metrics(run: Path) -> list[dict]:
    path = run / "metrics.csv"
    if not path.exists():
        return []
    with path.open() as f:
        return [{k: float(v) if k != "best" else v == "True" for k, v in r.items()} for r in csv.DictReader(f)]


def by_minute(rows: list[dict], minute: float) -> dict | None:
    """The last epoch that ended by `minute` minutes of the run's wall clock."""
    done = [r for r in rows if r["wall_s"] <= 60 * minute]
    return done[-1] if done else None


def checkpoints(minutes: float) -> list[float]:
    """The times the table reports: 5, 10, 15, 20 min below the budget, and the budget."""
    return [t for t in TIMES if t < minutes] + [minutes]


def summarise(name: str, rows: list[dict], minutes: float) -> dict:
    """One recipe's table row (NaN where the run has no epoch by then)."""
    within = [r for r in rows if r["wall_s"] <= 60 * minutes]
    out = {"recipe": name, "epochs": len(within),
           "samples_per_s": sum(r["samples_per_s"] for r in within) / len(within) if within else math.nan}
    best = max(within, key=lambda r: r["score"], default=None)
    out["best_score"] = best["score"] if best else math.nan
    out["best_epoch"] = int(best["epoch"]) if best else 0
    for t in checkpoints(minutes):
        r = by_minute(rows, t)
        for k in METRICS:
            out[f"{k}@{t:g}"] = r[k] if r else math.nan
    return out


def fmt(v, digits: int) -> str:
    return "–" if isinstance(v, float) and math.isnan(v) else f"{v:.{digits}f}"


def markdown(table: list[dict], minutes: float) -> str:
    times = checkpoints(minutes)
    final = f"@{minutes:g}"
    ran = [r for r in table if r["epochs"]]
    winner = max(ran, key=lambda r: r["best_score"])["recipe"] if ran else None  # best.pt is what export.py ships
    head = ([f"score {t:g} min" for t in times] + [f"{LABELS[k]} {minutes:g} min" for k in METRICS[1:]]
            + ["epochs", "samples/s", "best score (epoch)"])
    lines = [f"# Recipe study: {minutes:g} min of wall clock each", "",
             "Validation metrics of the last epoch that ended by each time; samples/s: mean training throughput.",
             "", "| recipe | " + " | ".join(head) + " |", "|" + " --- |" * (len(head) + 1)]
    for r in table:
        name = f"**{r['recipe']}**" if r["recipe"] == winner else r["recipe"]
        cells = ([fmt(r[f"score@{t:g}"], 4) for t in times]
                 + [fmt(r[k + final], 2 if k != "size_mae_m" else 4) for k in METRICS[1:]]
                 + [str(r["epochs"]), fmt(r["samples_per_s"], 0),
                    f"{fmt(r['best_score'], 4)} ({r['best_epoch']})" if r["epochs"] else "–"])
        lines.append(f"| {name} | " + " | ".join(cells) + " |")
    lines += ["", f"Best recipe (best validation score within {minutes:g} min): **{winner}**." if winner
              else "No recipe has an epoch yet."]
    return "\n".join(lines) + "\n"


def write_tables(out: Path, names: list[str], minutes: float) -> list[dict]:
    table = [summarise(n, read_metrics(out / n), minutes) for n in names]
    out.mkdir(parents=True, exist_ok=True)
    (out / "table.md").write_text(markdown(table, minutes))
    with (out / "table.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(table[0]))
        w.writeheader()
        w.writerows(table)
    return table


# -------------------------------------------------------------------------------------------- main

def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=20.0, help="wall-clock budget of every recipe")
    ap.add_argument("--study", default="recipes", choices=list(STUDIES),
                    help="which recipes: the first study's, or the campaign's next phase's")
    ap.add_argument("--only", default="", help="comma-separated recipe names (default: all)")
    ap.add_argument("--base", help="the config every recipe overrides (default: the study's)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a train.py override for every recipe (repeatable; paths relative to tools/train, where "
                         "train.py runs), e.g. num_threads=2")
    ap.add_argument("--out", help="study folder (default: out/recipe_study, out/next_phase_study)")
    ap.add_argument("--dry-run", action="store_true", help="print what would run, run nothing")
    a = ap.parse_args(argv)
    recipes, base, out = STUDIES[a.study]
    base, out = Path(a.base or base).resolve(), Path(a.out or out).resolve()
    names = [n.strip() for n in a.only.split(",") if n.strip()] or list(recipes)
    unknown = [n for n in names if n not in recipes]
    if unknown:
        ap.error(f"unknown recipes {unknown}; known: {', '.join(recipes)}")
    shared = dict(kv.split("=", 1) for kv in a.set)
    listed = [n for n in recipes if n in names or (out / n).exists()]  # --only adds to the table, never drops rows
    failed = []
    for name in names:
        run = out / name
        if reached(run, a.minutes):
            print(f"{name}: done ({a.minutes:g} min reached), skipped")
            continue
        cmd = command(str(base), {**recipes[name], **shared}, run, a.minutes)
        print(f"{name}: {' '.join(cmd)}", flush=True)
        if a.dry_run:
            continue
        if subprocess.run(cmd, cwd=KIT).returncode:
            failed.append(name)
        write_tables(out, listed, a.minutes)  # after every run: a long study shows what it has so far
    if not a.dry_run:
        write_tables(out, listed, a.minutes)
        print(f"wrote {out / 'table.md'} and {out / 'table.csv'}")
    if failed:
        print(f"failed: {', '.join(failed)}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())

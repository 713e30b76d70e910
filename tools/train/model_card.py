"""Writes the model card (models/trajdecoder.md) from evaluate.py's JSON and the training run's files.

    cd tools/train
    ../../.venv/bin/python model_card.py --eval ../../out/default_cpu/eval_test.json \
        --run ../../out/default_cpu --onnx ../../models/trajdecoder.onnx \
        --train-config ../../configs/dataset/train.toml --test-config ../../configs/dataset/test.toml \
        --command "bash tools/train/train_default.sh" --out ../../models/trajdecoder.md

Everything in the card is read from those files (nothing is typed in by hand): the data configs and
seeds, the training config, wall time and hardware, the test metrics beside the paper's Transformer
column and per-class table, every target of issue 13 beside its measurement (test set, duration
sweep, demo, latency) and, for the test set's missed ones, the measured evidence on what would
close them (the validation curve's last epochs, the slices by completeness and size).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from evaluate import LABELS, fmt, markdown  # noqa: E402
from metrics import HIGHER_IS_BETTER  # noqa: E402
from campaign import plateau_line, read_rows  # noqa: E402
from paths import repo_path  # noqa: E402

PAPER_OPERATING_DOMAIN = {"f1_classif": 85.7, "eg_mean_deg": 11.5, "f1_seg": 95.0}  # "over 85.7 %", "below 11.5°", "over 95 %"


def read_curve(run: Path) -> list[dict]:
    return [{k: (float(v) if k not in ("best",) else v == "True") for k, v in row.items()}
            for row in read_rows(run / "metrics.csv")]


def curve_evidence(curve: list[dict], key: str) -> str:
    """How the validation metric moved over the last epochs (still moving means more epochs help)."""
    if len(curve) < 2:
        return "no validation curve recorded"
    last = curve[-1]
    back = curve[max(0, len(curve) - 4)]
    span = int(last["epoch"] - back["epoch"])
    delta = last[key] - back[key]
    return (f"validation {LABELS.get(key, key)} went {fmt(back[key], key)} → {fmt(last[key], key)} over the last "
            f"{span} epochs (Δ {delta:+.4f}); lr at the end {last['lr']:.2e}")


SWEEP_ACCURACY_TARGETS = ((5.0, 90.0), (float("inf"), 97.0))  # class accuracy %: T_exec up to 5 s, from 6 s
DEMO_EXACT_PCT_MIN, DEMO_MESSAGES_PER_SPURIOUS = 99.0, 50  # per receiver: src/demo.rs meets_targets
LATENCY_MS_MAX = 2.0  # one window, ONNX Runtime
# issue 27, the held-out recipe through the receiver's path: word (class) accuracy % at 4 s and from
# 6 s (none set between); size level and direction % at the codebook's duration
HELDOUT_WORD_AT_4S_PCT, HELDOUT_WORD_FROM_6S_PCT = 95.0, 99.0
HELDOUT_PART_TARGET_PCT, CODEBOOK_DURATION_S = 99.0, 8.0


def sweep_target(t_exec_s: float) -> float:
    return next(t for upto, t in SWEEP_ACCURACY_TARGETS if t_exec_s <= upto)


def target_row(where: str, what: str, value: float, target: float, higher_is_better: bool, digits: int) -> tuple:
    short = (target - value) if higher_is_better else (value - target)
    bound = "≥" if higher_is_better else "≤"
    met = "yes" if short <= 0 else f"**no**, short by {short:.{digits}f}"
    return (where, what, f"{value:.{digits}f}", f"{bound} {target:.{digits}f}", met, short > 0)


def heldout_target_rows(heldout: list[dict]) -> list[tuple]:
    """The held-out recipe's targets (issue 27), for the rows of heldout.py's JSON that have one."""
    rows = []
    for r in (x for x in heldout if x["recipe"] == "paper"):
        t = r["duration_s"]
        target = HELDOUT_WORD_FROM_6S_PCT if t >= 6.0 else HELDOUT_WORD_AT_4S_PCT if t == 4.0 else None
        if target is not None:
            rows.append(target_row("held-out recipe", f"word (class) accuracy (%) ↑ at T_exec {t:g} s",
                                   r["word %"], target, True, 1))
        if t == CODEBOOK_DURATION_S:
            for k in ("level", "direction"):
                rows.append(target_row("held-out recipe", f"{k} (%) ↑ at T_exec {t:g} s", r[f"{k} %"],
                                       HELDOUT_PART_TARGET_PCT, True, 1))
    return rows


def target_rows(report: dict, sweep: dict | None = None, demo: dict | None = None,
                heldout: list[dict] | None = None) -> list[tuple]:
    """Every target of issue 13 the card has a measurement for: (set, measure, ours, target, met, missed)."""
    rows = []
    for k, g in report["gaps"].items():
        rows.append(target_row("test set", f"{LABELS[k]}{' (normal head)' if k.startswith(('eg_', 'acc_')) else ''}",
                               g["value"], g["target"], k in HIGHER_IS_BETTER, 4 if k.startswith("size_m") else 2))
    seg = report.get("segment_normal", {}).get("segment")
    if seg:
        for k in ("eg_mean_deg", "eg_median_deg", "acc_30deg"):
            g = report["gaps"].get(k)
            if g:
                rows.append(target_row("test set", f"{LABELS[k]} (PCA of the segment)", seg[k], g["target"],
                                       k in HIGHER_IS_BETTER, 2))
    for r in (sweep or {}).get("durations") or []:
        rows.append(target_row("duration sweep", f"class accuracy (%) ↑ at T_exec {r['t_exec_s']:g} s",
                               r["class_accuracy_pct"], sweep_target(r["t_exec_s"]), True, 1))
    if demo:
        n = len(demo["sent"])
        for rx in demo["receivers"]:
            p = rx["placement"]["range_m"]
            exact = 100 * sum(o["correct"] for o in rx["outcomes"]) / max(len(rx["outcomes"]), 1)
            rows.append(target_row(f"demo, {n} messages", f"exact (%) ↑ at {p:g} m", exact, DEMO_EXACT_PCT_MIN, True, 1))
            rows.append(target_row(f"demo, {n} messages", f"spurious readings ↓ at {p:g} m", rx["spurious"],
                                   n // DEMO_MESSAGES_PER_SPURIOUS, False, 0))
    rows += heldout_target_rows(heldout or [])
    if report.get("latency_ms") is not None:
        rows.append(target_row("inference", "latency per window (ms) ↓, ONNX Runtime, batch 1, one thread",
                               report["latency_ms"], LATENCY_MS_MAX, False, 2))
    return rows


def gap_section(report: dict, curve: list[dict], sweep: dict | None = None, demo: dict | None = None,
                heldout: list[dict] | None = None) -> list[str]:
    """Every target beside its measurement, then, for the test set's missed ones, the evidence on what
    would close them (the validation curve's last epochs, the slices by completeness and size)."""
    rows = target_rows(report, sweep, demo, heldout)
    missed = [r for r in rows if r[5]]
    lines = [f"{len(missed)} of the {len(rows)} measured targets are missed." if missed else
             f"All {len(rows)} measured targets are met.", "",
             "| set | measure | ours | target | met |", "| --- | --- | ---: | ---: | --- |",
             *[f"| {' | '.join(r[:5])} |" for r in rows]]
    test_missed = {k: g for k, g in report["gaps"].items() if not g["met"]}
    if not test_missed:
        return lines
    lines += ["", "The validation curve at the end of training, for each missed test-set target:", "",
              *[f"- {LABELS[k]}: {curve_evidence(curve, k)}" for k in test_missed]]
    dom = report["slices"].get("operating domain (Φ_r ≥ 0.6, size ≥ 0.4 m)", {})
    lines += ["", "Where the errors are (test set, communicative windows; full table below): "]
    for name in ("communicative, Φ_r < 0.6", "communicative, Φ_r ≥ 0.6"):
        s = report["slices"].get(name, {})
        if s.get("n"):
            lines.append(f"- {name}: n = {s['n']}, F1 classif {fmt(s.get('f1_classif'))}, F1 seg {fmt(s.get('f1_seg'))}, "
                         f"MAE {fmt(s.get('size_mae_m'), 'size_mae_m')} m, mean E_G {fmt(s.get('eg_mean_deg'))}°")
    if dom.get("n"):
        lines.append(f"- the paper's operating domain (Φ_r ≥ 0.6, size ≥ 0.4 m; the paper reports F1 classif > "
                     f"{PAPER_OPERATING_DOMAIN['f1_classif']} %, mean E_G < {PAPER_OPERATING_DOMAIN['eg_mean_deg']}°, "
                     f"F1 seg > {PAPER_OPERATING_DOMAIN['f1_seg']} % there): ours F1 classif {fmt(dom.get('f1_classif'))}, "
                     f"mean E_G {fmt(dom.get('eg_mean_deg'))}°, F1 seg {fmt(dom.get('f1_seg'))}")
    lines += ["", "What would close the gaps is read off these measurements only: a validation curve still "
              "improving at the last epoch says more epochs (or the full-size config/full_gpu.py run on the "
              "whole train set) would help; a gap concentrated in the Φ_r < 0.6 slice is the partial-kineme "
              "regime the paper also finds hard. Runs that test a remedy belong in this card with their numbers."]
    return lines


def optimiser_line(cfg: dict) -> str:
    """The optimiser, schedule and stopping rule of a training config (train.py's defaults where a
    config predates an option)."""
    if cfg.get("optimizer", "adam") == "adamw":
        opt = f"AdamW (weight decay {cfg.get('weight_decay')})"
    else:
        opt = "Adam"
    if cfg.get("schedule", "plateau") == "cosine":
        sched = f"linear warm-up over {cfg.get('warmup_steps')} steps to lr, then cosine decay to {cfg.get('min_lr')}"
    else:
        sched = f"ReduceLROnPlateau (factor {cfg.get('lr_factor')}, patience {cfg.get('lr_patience')})"
    smoothing = f", label smoothing {cfg['label_smoothing']}" if cfg.get("label_smoothing") else ""
    if cfg.get("schedule") == "cosine" and cfg.get("max_epochs") and not cfg.get("max_minutes"):
        sched += f" at epoch {cfg['max_epochs']}"
    patience = cfg.get("early_stop_patience") or 0
    stop = (f"early stopping (patience {patience}) on the validation score" if patience < 1000
            else "no early stopping (the best validation score is kept)")
    return (f"- optimiser: {opt}, lr {cfg.get('learning_rate')}, batch {cfg.get('batch_size')}, {sched}{smoothing} "
            f"and {stop}; seed {cfg.get('seed')}")


def train_data(cfg: dict, info: dict) -> str:
    """What a run trained on: fixed shards, or a fresh set each epoch from the generator (online)."""
    if not cfg.get("online_config"):
        return f"`{cfg.get('train_dir')}` shards {cfg.get('train_shards') or 'all'} ({info.get('train_samples')} samples)"
    configs = cfg["online_config"].split(",")
    shares = list(cfg.get("online_shares") or []) or [1.0 / len(configs)] * len(configs)
    mix = ", ".join(f"{100 * w:.0f} % `{c}`" for c, w in zip(configs, shares))
    return (f"a fresh set of {cfg.get('online_samples')} samples every epoch from the Rust generator ({mix}; "
            f"seed {cfg.get('online_seed_base')} + epoch)")


def run_summary(run: Path) -> list[str]:
    """Data, config and timing lines of one training run (train.py's out_dir)."""
    info = json.loads((run / "train_info.json").read_text()) if (run / "train_info.json").exists() else {}
    cfg = info.get("config", {})
    state = info.get("state", {})
    wall = state.get("wall_s", float("nan"))
    start = f"; started from `{cfg.get('init_ckpt')}`" if cfg.get("init_from") == "finetune" else ""
    return [
        f"- data: {train_data(cfg, info)}; validation `{cfg.get('val_dir') or cfg.get('train_dir')}` shards "
        f"{cfg.get('val_shards') or '(tail)'} ({info.get('val_samples')} samples)",
        f"- config files: {', '.join(cfg.get('config_files', [])) or '–'}{start}",
        optimiser_line(cfg),
        f"- ran {state.get('epoch')} epochs, best at epoch {state.get('best_epoch')} (validation score "
        f"{state.get('best_score', float('nan')):.4f})",
        f"- wall time {wall / 60:.1f} min on {info.get('hardware')}, torch {info.get('torch')}; training "
        f"throughput {state.get('train_samples_per_s', float('nan')):.0f} samples/s (last epoch)",
    ]


def curve_table(curve: list[dict]) -> list[str]:
    keys = ("f1_classif", "f1_seg", "size_mae_m", "eg_mean_deg", "score")
    lines = ["| epoch | lr | train loss | " + " | ".join(LABELS[k] for k in keys) + " |",
             "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in curve:
        lines.append(f"| {int(r['epoch'])} | {r['lr']:.1e} | {r['loss_total']:.4f} | " + " | ".join(
            fmt(r[k], k) if k != "score" else f"{r[k]:.4f}" for k in keys) + " |")
    return lines


def experiments_section(experiments: list[tuple[str, Path]]) -> list[str]:
    """Each experiment's validation metrics after its last epoch (tools/train/experiments.sh runs them)."""
    if not experiments:
        return []
    keys = ("f1_classif", "f1_seg", "size_mae_m", "eg_mean_deg", "score")
    lines = ["## Experiments behind the choices", "",
             "Short runs, each read from its own `metrics.csv`; `bash tools/train/experiments.sh` repeats them.", "",
             "| run | epochs | validation | " + " | ".join(LABELS[k] for k in keys) + " |",
             "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: |"]
    for label, run in experiments:
        curve = read_curve(run)
        if not curve:
            lines.append(f"| {label} | – | (no metrics.csv in {run}) | | | | | |")
            continue
        info = json.loads((run / "train_info.json").read_text()) if (run / "train_info.json").exists() else {}
        cfg = info.get("config", {})
        last = curve[-1]
        val = f"{Path(cfg.get('val_dir', '?')).name} shard {cfg.get('val_shards', '?')}" if cfg else "–"
        lines.append(f"| {label} | {int(last['epoch'])} | {val} | " + " | ".join(
            fmt(last[k], k) if k != "score" else f"{last[k]:.4f}" for k in keys) + " |")
    return lines + [""]


# The campaign's studies (folders under campaign/): the heading each gets in the card, what it chose
CAMPAIGN_STUDIES = (("recipe_study_10min", "The recipe study behind it", "the campaign's recipe"),
                    ("next_phase_study_20min", "The study behind the second phase", "the second phase"))


def campaign_section(campaign: Path, shipped: dict, card_dir: Path, shipped_phase: str = "run") -> list[str]:
    """The training campaign (campaign.py): its phases, where the shipped weights come from, the
    sessions (wall time, hardware, what else ran), the curve over all of them, and the studies that
    chose each phase's recipe."""
    sessions = read_rows(campaign / "sessions.csv")
    if not sessions:
        return []
    hours = sum(float(r["wall_min"]) for r in sessions) / 60
    rel = lambda p: os.path.relpath(p, card_dir)  # noqa: E731 (links from the card)
    phases: dict[str, list[str]] = {}
    for r in sessions:
        phases.setdefault(r["phase"], []).append(r["session"])
    listed = ", ".join(f"`{name}` (sessions {ids[0]}–{ids[-1]})" for name, ids in phases.items())
    top = max(sessions, key=lambda r: float(r["best_score"]))  # sessions.csv rounds scores to 4 digits
    not_shipped = (f" The campaign's best validation score, {float(top['best_score']):.4f} (`{top['phase']}` epoch "
                   f"{top['best_epoch']}), is not what ships: its record below says why."
                   if float(top["best_score"]) > shipped.get("best_score", float("inf")) + 5e-5 else "")
    lines = ["## The campaign", "",
             f"{len(sessions)} sessions of `tools/train/campaign.py` ({hours:.1f} h of training in all), in "
             f"{len(phases)} phase{'s' if len(phases) > 1 else ''}: {listed}. Each phase is one run, resumed from its "
             f"committed state in `{repo_path(campaign)}/PHASE` (weights, optimiser, schedule, RNG, data cursor). "
             f"The shipped weights are the best checkpoint of `{shipped_phase}`: epoch {shipped.get('best_epoch')}, "
             f"validation score {shipped.get('best_score', float('nan')):.4f}.{not_shipped} Plateau reading (issue 13's "
             f"done-when): {plateau_line(sessions)}.", "",
             f"![validation score over the campaign]({rel(campaign / 'curve.svg')})", "",
             "| session | phase | date | epochs | minutes | samples/s | hardware | best score (epoch) | beside it |",
             "| ---: | --- | --- | --- | ---: | ---: | --- | --- | --- |"]
    for r in sessions:
        lines.append(f"| {r['session']} | {r['phase']} | {r['date']} | {r['first_epoch']}–{r['last_epoch']} | "
                     f"{float(r['wall_min']):.1f} | {float(r['samples_per_s']):.0f} | {r['hardware']} | "
                     f"{float(r['best_score']):.4f} ({r['best_epoch']}) | {r['note']} |")
    records = sorted(campaign.glob("*.md"))
    if records:
        lines += ["", "Records of the checks made on the campaign's models (ship checks of candidates not shipped, "
                  "the codebook's kineme duration), each with its table and what it decided: "
                  + ", ".join(f"[{c.stem}]({rel(c)})" for c in records) + "."]
    for folder, heading, chose in CAMPAIGN_STUDIES:
        study = campaign / folder
        if (study / "table.md").exists():
            body = (study / "table.md").read_text().split("\n", 1)[1].strip()
            lines += ["", f"### {heading}", "",
                      f"Equal wall clock per recipe on the same data and validation set; what each recipe is, what "
                      f"lost and why it chose {chose}: [{repo_path(study / 'README.md')}]"
                      f"({rel(study / 'README.md')}).", "", body]
    return lines + [""]


def extra_eval_section(title: str, report: dict) -> list[str]:
    d = report["dataset"]
    return [f"## {title}", "", f"Test set {d['name']} (seed {d['seed']}, {d['samples']} samples). The paper reports "
            f"F1 classif > {PAPER_OPERATING_DOMAIN['f1_classif']} %, mean E_G < {PAPER_OPERATING_DOMAIN['eg_mean_deg']}° "
            f"and F1 seg > {PAPER_OPERATING_DOMAIN['f1_seg']} % in its operating domain.", "", markdown(report), ""]


def demo_section(summary: dict, command: str) -> list[str]:
    """Per-range decoding of a `swarmsign demo --summary` run: the model in the live receiver."""
    sent = summary["sent"]
    lines = ["## Live decoding: `swarmsign demo`", "",
             f"    {command}", "",
             f"{len(sent)} messages flown by the simulated transmitter, observed through the camera model and decoded "
             "by `listen` (exact: word, size level and direction all right; latency: from the kineme's end to the "
             "report).", "",
             "| range (m) | bearing (°) | exact | exact % | word % | level % | direction % | spurious | "
             "latency median (s) | latency p90 (s) | under 1 s |",
             "| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for rx in summary["receivers"]:
        out = rx["outcomes"]
        n = len(out)

        def share(part: str) -> float:
            return 100 * sum(1 for o in out if o["decoded"] and o["decoded"][part] == sent[o["sent"]]["message"][part]) / n

        lat = sorted(o["latency_s"] for o in out if o["latency_s"] is not None)
        exact = sum(o["correct"] for o in out)
        q = (lambda f: lat[round((len(lat) - 1) * f)]) if lat else (lambda f: float("nan"))
        under = 100 * sum(1 for v in lat if v < 1.0) / max(len(lat), 1)
        p = rx["placement"]
        lines.append(f"| {p['range_m']:.1f} | {p['bearing_deg']:.0f} | {exact}/{n} | {100 * exact / n:.1f} | "
                     f"{share('word'):.0f} | {share('level'):.0f} | {share('direction'):.0f} | {rx['spurious']} | "
                     f"{q(0.5):.2f} | {q(0.9):.2f} | {under:.0f} % |")
    inside = [rx for rx in summary["receivers"] if rx["placement"]["range_m"] <= 6.0]
    if inside:
        readings = sum(len(rx["outcomes"]) for rx in inside)
        exact = sum(o["correct"] for rx in inside for o in rx["outcomes"])
        lines += ["", f"Within 6 m (the paper's operating domain): {exact} of {readings} readings exact "
                  f"({100 * exact / readings:.1f} %)."]
    return lines + [""]


def duration_section(eval_report: dict) -> list[str]:
    """The duration sweep of `swarmsign eval` (its report.json): how short a kineme may be."""
    rows = eval_report.get("durations") or []
    if not rows:
        return []
    lines = ["## Duration sweep", "",
             "Centred complete kinemes of the codebook's sizes, 4 m ahead, drawn afresh at each kineme duration "
             "(`swarmsign eval`, src/eval/sweep.rs). Targets: class accuracy >= 90 % from 3 to 5 s, >= 97 % from 6 s.",
             "", "| T_exec (s) | windows | class accuracy % | size MAE (m) | median E_G (°) |",
             "| ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        eg = "–" if r["eg_median_deg"] is None else f"{r['eg_median_deg']:.1f}"
        lines.append(f"| {r['t_exec_s']:g} | {r['samples']} | {r['class_accuracy_pct']:.1f} | "
                     f"{r['size_mae_m']:.3f} | {eg} |")
    return lines + [""]


def heldout_section(rows: list[dict]) -> list[str]:
    """tools/train/heldout.py's JSON: the held-out recipe beside our own plans, through the receiver."""
    lines = ["## Held-out recipe: the paper's degree-8 kinemes (tools/train/heldout.py)", "",
             "Every codebook message (each word, level and direction; the sign-free shapes on their three axes) "
             "centred 4 m ahead of a receiver, between the protocol's 2 s transit and 4 s hover and its 1.5 s hover, "
             "flown exactly. `paper`: our waypoints and the paper's time allocation, the path solved by the PyPI "
             "package minsnap-trajectories (degree 8, its defaults), which no training set has seen; `ours`: our own "
             "plans. Observed with the training noise (`swarmsign observe`) and read by `swarmsign listen --replay` "
             "on a copy of the codebook at each duration; exact = word, level and direction.", "",
             "| recipe | T_exec (s) | kinemes | exact % | word % | level % | direction % | found % | spurious |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        lines.append(f"| {r['recipe']} | {r['duration_s']:g} | {r['kinemes']} | {r['exact %']:.1f} | {r['word %']:.1f} | "
                     f"{r['level %']:.1f} | {r['direction %']:.1f} | {r['found %']:.1f} | {r['spurious']} |")
    for r in rows:
        if r["recipe"] == "paper" and r["duration_s"] == CODEBOOK_DURATION_S and r["misses"]:
            by_shape: dict[str, int] = {}
            for m in r["misses"]:
                by_shape[m["shape"]] = by_shape.get(m["shape"], 0) + 1
            worst = ", ".join(f"{k} {v}" for k, v in sorted(by_shape.items(), key=lambda kv: -kv[1]))
            lines += ["", f"Misses of the paper's kinemes at {r['duration_s']:g} s, by shape: {worst}."]
    return lines + [""]


def card(report: dict, run: Path, onnx: Path, train_config: Path, test_config: Path, command: str,
         stages: list[tuple[str, Path]] = (), run_label: str = "", extra_evals: list[tuple[str, dict]] = (),
         experiments: list[tuple[str, Path]] = (), demo: tuple[dict, str] | None = None,
         sweep: dict | None = None, campaign: Path | None = None, card_dir: Path = Path("."),
         heldout: list[dict] | None = None) -> str:
    """`stages` are the training stages before `run` (the last one), in order, with their labels;
    `campaign` is campaign.py's folder when `run` is its run."""
    all_stages = [*stages, (run_label, run)]
    first = all_stages[0][1]  # the run on the train distribution
    info = json.loads((first / "train_info.json").read_text()) if (first / "train_info.json").exists() else {}
    cfg = info.get("config", {})
    meta = json.loads(onnx.with_suffix(".json").read_text()) if onnx.with_suffix(".json").exists() else {}
    margs = meta.get("model_args", {})
    staged = len(all_stages) > 1
    training = []
    for k, (label, stage_run) in enumerate(all_stages):
        if staged:
            training += [f"### Stage {k + 1}: {label}", ""]
        training += [*run_summary(stage_run), ""]
    curves = []
    for k, (label, stage_run) in enumerate(all_stages):
        title = f"## Validation curve, stage {k + 1} ({label})" if staged else "## Validation curve"
        curves += [title, "", *curve_table(read_curve(stage_run)), ""]
    campaign_lines = campaign_section(campaign, meta.get("state", {}), card_dir, run.name) if campaign else []
    lines = [
        "# trajdecoder: the default 3DTrajDecoder", "",
        f"`{onnx.name}`: the paper's multi-task Transformer (3DTrajDecoder) trained by `tools/train` on the "
        "procedural dataset. Input `poses` f32 [batch, 360, 9] (position in the observer frame, m, then R6D); "
        "outputs `class_logits` [b, 10], `seg_logits` [b, 360, 10], `size` [b] (m), `normal` [b, 3] (unit). "
        "Feature building is inside the graph; the ONNX metadata carries the class names, rate, window and the "
        "training and dataset configs.", "",
        "Normal sign: for lemniscate and lissajous the traversal fixes no sign (src/kineme/shapes.rs); their label "
        "is flipped into the camera's half-space (normal · centre ≤ 0, src/dataset/labels.rs), so the decoder learns "
        "that convention, and E_G is measured against it.", "",
        "## Reproduce", "", f"    {command}", "",
        "## Data", "",
        f"- train: {train_data(cfg, info)}" if cfg.get("online_config") else
        f"- train: `{train_config}`, shards {cfg.get('train_shards') or 'all'}: {info.get('train_samples')} samples",
        f"- validation (picks the best checkpoint): shards {cfg.get('val_shards') or '(tail of train)'} of `{cfg.get('val_dir') or cfg.get('train_dir')}`: "
        f"{info.get('val_samples')} samples",
        f"- test: `{test_config}` (name {report['dataset']['name']}, seed {report['dataset']['seed']}): "
        f"{report['dataset']['samples']} samples, generator version {report['dataset']['generator_version']}",
        *[f"- stage {k + 1}: {label}" for k, (label, _) in enumerate(all_stages) if staged and k > 0], "",
        "## Training", "",
        f"- model: d_model {margs.get('d_model')}, {margs.get('n_layer')} layers, {margs.get('n_head')} heads, "
        f"d_ff {margs.get('d_ff')}, features {margs.get('features')}, k = {margs.get('k')}; "
        f"{info.get('parameters', 0):,} parameters", "",
        *training,
        *campaign_lines,
        "## Test metrics beside the paper", "", markdown(report), "",
        *[line for title, r in extra_evals for line in extra_eval_section(title, r)],
        *(demo_section(*demo) if demo else []),
        *(duration_section(sweep) if sweep else []),
        *(heldout_section(heldout) if heldout else []),
        "## Targets: met and missed", "",
        *gap_section(report, read_curve(first), sweep, demo[0] if demo else None, heldout), "",
        *experiments_section(list(experiments)),
        *curves,
    ]
    return "\n".join(lines).rstrip("\n") + "\n"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--eval", required=True)
    ap.add_argument("--run", required=True, help="train.py out_dir")
    ap.add_argument("--onnx", required=True)
    ap.add_argument("--train-config", required=True)
    ap.add_argument("--test-config", required=True)
    ap.add_argument("--command", required=True, help="the one command that reproduces the model")
    ap.add_argument("--out", required=True)
    ap.add_argument("--stage", action="append", default=[], metavar="LABEL=DIR",
                    help="an earlier training stage (train.py out_dir), in order; --run is the last")
    ap.add_argument("--run-label", default="", help="what the last stage (--run) trained on")
    ap.add_argument("--extra-eval", action="append", default=[], metavar="TITLE=JSON",
                    help="evaluate.py JSON on another test set, under its own section")
    ap.add_argument("--experiment", action="append", default=[], metavar="LABEL=DIR",
                    help="a short run (train.py out_dir) to list under the experiments")
    ap.add_argument("--demo-summary", help="`swarmsign demo --summary` JSON of a run with this model")
    ap.add_argument("--demo-command", default="", help="the command that made --demo-summary")
    ap.add_argument("--sweep", help="`swarmsign eval` report.json of this model: its duration sweep")
    ap.add_argument("--campaign", help="campaign.py's folder, when --run is its run: sessions, curve, recipe study")
    ap.add_argument("--heldout", help="tools/train/heldout.py's JSON of this model: the held-out recipe")
    a = ap.parse_args(argv)

    def pairs(items):
        return [(e.split("=", 1)[0], e.split("=", 1)[1]) for e in items]

    text = card(json.loads(Path(a.eval).read_text()), Path(a.run), Path(a.onnx), Path(a.train_config),
                Path(a.test_config), a.command, stages=[(k, Path(v)) for k, v in pairs(a.stage)],
                run_label=a.run_label,
                extra_evals=[(k, json.loads(Path(v).read_text())) for k, v in pairs(a.extra_eval)],
                experiments=[(k, Path(v)) for k, v in pairs(a.experiment)],
                demo=(json.loads(Path(a.demo_summary).read_text()), a.demo_command) if a.demo_summary else None,
                sweep=json.loads(Path(a.sweep).read_text()) if a.sweep else None,
                campaign=Path(a.campaign) if a.campaign else None, card_dir=Path(a.out).resolve().parent,
                heldout=json.loads(Path(a.heldout).read_text()) if a.heldout else None)
    Path(a.out).write_text(text)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()

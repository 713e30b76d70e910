"""The decoder campaign (issue 13): one training run, continued session after session.

    cd tools/train
    ../../.venv/bin/python campaign.py --minutes 90 --note "nothing else running"   # train this session
    ../../.venv/bin/python campaign.py --status                                     # where the run stands

The campaign runs in phases (PHASES), one run each, trained by its config (applied over the configs
of the phases before it, so it says only what changes) up to the max_epochs it must set; a session
trains the first phase that has not reached it. A run lives in campaign/RUN/: ckpt.pt (weights,
optimiser, schedule, RNG and data cursor: what the next session resumes from),
best.pt, metrics.csv (its curve over every session) and train_info.json, all committed. The first
phase starts from the weights of models/trajdecoder.onnx (import_onnx.py), a later one from the best
checkpoint of the phase before (its config says what changes, e.g. grow_layers), and every later
session of a phase from its ckpt.pt. `--minutes` is this session's budget: train.py starts no epoch
that would end past it. After the session a row goes to campaign/sessions.csv (phase, date, epochs,
wall minutes, samples/s, hardware, best score, the note: say what else ran on the machine) and
campaign/curve.svg is redrawn (validation score against training hours over all phases, a line at
each session's start). `--best-ckpt` prints the checkpoint to ship: the best over all phases.
`--status` ends with the done-when's plateau reading (plateau_line). `--nproc N` trains on N local
GPUs (or N CPU processes): train.py under torchrun, the same recipe (distributed.py).
"""

from __future__ import annotations

import argparse
import csv
import datetime as dt
import json
import subprocess
import sys
from pathlib import Path

KIT = Path(__file__).resolve().parent
CAMPAIGN = KIT / "campaign"
# (run folder under CAMPAIGN, its config), in training order
PHASES = (("run", KIT / "config" / "campaign.py"),         # d64, 3 layers: 280 epochs (sessions 1-11)
          ("run_l6", KIT / "config" / "campaign_l6.py"),  # grown to 6 layers (recipe_study --study next_phase)
          ("run_flown", KIT / "config" / "campaign_flown.py"),  # issue 27: a quarter of the data flown by PX4/AP models
          ("run_flown3", KIT / "config" / "campaign_flown3.py"),  # the same on 3 layers (ship_check_session16.md)
          ("run_stray", KIT / "config" / "campaign_stray.py"))  # issue 26: PX4's real stray, 30 % flown
# A phase's first session starts from the best.pt of the phase before it, unless named here.
START_FROM = {"run_flown3": "run", "run_stray": "run"}
SESSIONS = CAMPAIGN / "sessions.csv"
SHIPPED = KIT.parents[1] / "models" / "trajdecoder.onnx"
SESSION_FIELDS = ["session", "phase", "date", "first_epoch", "last_epoch", "wall_min", "samples_per_s", "hardware",
                  "best_score", "best_epoch", "last_score", "note"]


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def planned_epochs(config: Path) -> int:
    """The max_epochs a phase's config sets: where the phase ends (train.py reads the same file)."""
    scope: dict = {}
    exec(compile(config.read_text(), str(config), "exec"), scope)
    if not isinstance(scope.get("max_epochs"), int):
        raise ValueError(f"{config}: a campaign phase's config must set max_epochs, where the phase ends")
    return scope["max_epochs"]


def trained_epochs(run: str) -> int:
    return len(read_rows(CAMPAIGN / run / "metrics.csv"))


def current_phase() -> int | None:
    """The index in PHASES of the first phase short of its planned epochs (None: all are trained)."""
    return next((i for i, (run, config) in enumerate(PHASES) if trained_epochs(run) < planned_epochs(config)), None)


def train_command(phase: int, minutes: float, start_from: Path | None, swarmsign_bin: str = "",
                  nproc: int = 1) -> list[str]:
    """train.py's command line for a phase: resume its run, or (its first session) start from
    `start_from`; with `nproc` > 1, under torchrun on this machine, one rank per GPU."""
    init = ["--init_from=resume"] if start_from is None else ["--init_from=finetune", f"--init_ckpt={start_from}"]
    configs = [str(config) for _, config in PHASES[:phase + 1]]  # each phase's config overrides the last's
    binary = [f"--swarmsign_bin={Path(swarmsign_bin).resolve()}"] if swarmsign_bin else []
    launch = ["-m", "torch.distributed.run", "--standalone", f"--nproc_per_node={nproc}"] if nproc > 1 else []
    return [sys.executable, *launch, str(KIT / "train.py"), *configs, *init, f"--session_minutes={float(minutes)}",
            *binary]


def record_session(phase: int, before: int, note: str) -> dict:
    """Appends this session's row to sessions.csv from the phase run's metrics and train_info.json."""
    run = CAMPAIGN / PHASES[phase][0]
    curve = read_rows(run / "metrics.csv")
    info = json.loads((run / "train_info.json").read_text())
    mine = [r for r in curve if int(r["epoch"]) > before]
    if not mine:
        raise RuntimeError("the session trained no epoch")
    wall_before = float(curve[before - 1]["wall_s"]) if before else 0.0
    best = best_row(curve)
    sessions = read_rows(SESSIONS)
    row = {"session": len(sessions) + 1, "phase": PHASES[phase][0], "date": dt.date.today().isoformat(),
           "first_epoch": mine[0]["epoch"], "last_epoch": mine[-1]["epoch"],
           "wall_min": round((float(mine[-1]["wall_s"]) - wall_before) / 60, 1),
           "samples_per_s": round(sum(float(r["samples_per_s"]) for r in mine) / len(mine)),
           "hardware": info.get("hardware", ""), "best_score": round(float(best["score"]), 4),
           "best_epoch": best["epoch"], "last_score": round(float(mine[-1]["score"]), 4), "note": note}
    with SESSIONS.open("w", newline="") as f:  # rewritten whole: rows from before phases get their phase
        w = csv.DictWriter(f, fieldnames=SESSION_FIELDS)
        w.writeheader()
        w.writerows([{**r, "phase": r.get("phase") or PHASES[0][0]} for r in sessions] + [row])
    return row


def whole_curve() -> list[dict]:
    """Every phase's metrics rows in training order, each with its phase, wall_s counted from the
    campaign's start (a phase's own clock starts at 0)."""
    out, offset = [], 0.0
    for run, _ in PHASES:
        rows = read_rows(CAMPAIGN / run / "metrics.csv")
        out += [{**r, "phase": run, "wall_s": float(r["wall_s"]) + offset} for r in rows]
        offset += float(rows[-1]["wall_s"]) if rows else 0.0
    return out


def best_row(curve: list[dict]) -> dict:
    return max(curve, key=lambda r: float(r["score"]))


def curve_svg(curve: list[dict], sessions: list[dict], width: int = 640, height: int = 320) -> str:
    """Validation score against training hours (one line per phase), a dashed line where each session began."""
    pad = 48
    hours = [float(r["wall_s"]) / 3600 for r in curve]
    scores = [float(r["score"]) for r in curve]
    x_max = max(hours + [1e-6])
    lo, hi = min(scores), max(scores)
    lo, hi = (lo - 0.01, hi + 0.01) if hi - lo < 0.02 else (lo, hi)

    def x(h: float) -> float:
        return pad + (width - 2 * pad) * h / x_max

    def y(s: float) -> float:
        return height - pad - (height - 2 * pad) * (s - lo) / (hi - lo)

    by_epoch = {(r["phase"], int(r["epoch"])): float(r["wall_s"]) / 3600 for r in curve}
    parts = [f'<svg xmlns="http://www.w3.org/2000/svg" width="{width}" height="{height}" font-family="sans-serif" '
             f'font-size="11"><rect width="100%" height="100%" fill="white"/>',
             f'<line x1="{pad}" y1="{height - pad}" x2="{width - pad}" y2="{height - pad}" stroke="black"/>',
             f'<line x1="{pad}" y1="{pad}" x2="{pad}" y2="{height - pad}" stroke="black"/>',
             f'<text x="{width / 2}" y="{height - 12}" text-anchor="middle">training wall time (h)</text>',
             f'<text x="14" y="{height / 2}" transform="rotate(-90 14 {height / 2})" text-anchor="middle">'
             f'validation score</text>']
    for v in (lo, (lo + hi) / 2, hi):
        parts.append(f'<text x="{pad - 4}" y="{y(v) + 4:.1f}" text-anchor="end">{v:.3f}</text>')
    parts.append(f'<text x="{width - pad}" y="{height - pad + 14}" text-anchor="end">{x_max:.2f}</text>')
    for s in sessions:
        phase, first = s["phase"], int(s["first_epoch"])  # record_session gave every row its phase
        h = by_epoch.get((phase, first - 1), by_epoch.get((phase, first), 0.0))  # a phase's first epoch: its start
        parts.append(f'<line x1="{x(h):.1f}" y1="{pad}" x2="{x(h):.1f}" y2="{height - pad}" stroke="gray" '
                     f'stroke-dasharray="4 3"/><text x="{x(h) + 3:.1f}" y="{pad + 10}" fill="gray">'
                     f'session {s["session"]}</text>')
    colours = ("#1f77b4", "#d62728", "#2ca02c", "#9467bd")
    for i, (run, _) in enumerate(PHASES):  # one line per phase, named at its end
        mine = [(h, v) for h, v, r in zip(hours, scores, curve) if r["phase"] == run]
        if not mine:
            continue
        colour = colours[i % len(colours)]
        points = " ".join(f"{x(h):.1f},{y(v):.1f}" for h, v in mine)
        parts.append(f'<polyline points="{points}" fill="none" stroke="{colour}" stroke-width="1.5"/>')
        if len(PHASES) > 1:
            h, v = mine[-1]
            parts.append(f'<text x="{x(h) - 3:.1f}" y="{y(v) - 6:.1f}" text-anchor="end" fill="{colour}">{run}</text>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


PLATEAU_POINTS = 0.5  # issue 13's done-when: less than this gained over the last PLATEAU_SESSIONS sessions
PLATEAU_SESSIONS = 2


def plateau_line(sessions: list[dict]) -> str:
    """Issue 13's done-when on the score: the campaign's best validation score before its last two
    sessions and after them, and the gain in points (score x 100). Meaningful at the end of a
    schedule: mid-cosine the score is still expected to climb."""
    if len(sessions) <= PLATEAU_SESSIONS:
        return f"not readable before {PLATEAU_SESSIONS + 1} sessions"
    last = sessions[-PLATEAU_SESSIONS:]
    before = max(float(r["best_score"]) for r in sessions[:-PLATEAU_SESSIONS])
    after = max([before] + [float(r["best_score"]) for r in last])
    gain = 100 * (after - before)
    verdict = "holds" if gain < PLATEAU_POINTS else "does not hold"
    return (f"{gain:+.2f} points over sessions {last[0]['session']}–{last[-1]['session']} (best {before:.4f} before "
            f"them, {after:.4f} after); under {PLATEAU_POINTS} is a plateau: it {verdict}")


def status() -> str:
    curve, sessions = whole_curve(), read_rows(SESSIONS)
    if not curve:
        return "no campaign epoch yet: the first session starts from models/trajdecoder.onnx"
    best, last = best_row(curve), curve[-1]
    phase = current_phase()
    where = (f"phase {PHASES[phase][0]} ({phase + 1} of {len(PHASES)}), {trained_epochs(PHASES[phase][0])} of "
             f"{planned_epochs(PHASES[phase][1])} epochs" if phase is not None else "every phase trained")
    return (f"{len(sessions)} session(s), {len(curve)} epochs, {last['wall_s'] / 3600:.2f} h of training; {where}; "
            f"last score {float(last['score']):.4f}, best {float(best['score']):.4f} ({best['phase']} epoch "
            f"{best['epoch']}); lr {float(last['lr']):.2e}; plateau reading: {plateau_line(sessions)}")


def best_checkpoint() -> Path:
    """The best.pt of the phase whose best validation score is the campaign's best: what ships."""
    curve = whole_curve()
    if not curve:
        raise FileNotFoundError("no campaign epoch yet: nothing to ship")
    return CAMPAIGN / best_row(curve)["phase"] / "best.pt"


def start_phase(phase: int) -> str:
    """The run whose best.pt a later phase's first session fine-tunes (START_FROM, else the one before)."""
    return START_FROM.get(PHASES[phase][0], PHASES[phase - 1][0])


def start_point(phase: int) -> tuple[Path | None, bool]:
    """Where a session of `phase` starts: (None, False) resumes its ckpt.pt; else the checkpoint to
    fine-tune and whether it is a temporary import of the shipped ONNX file."""
    run = CAMPAIGN / PHASES[phase][0]
    if (run / "ckpt.pt").exists():
        return None, False
    if phase > 0:
        return CAMPAIGN / start_phase(phase) / "best.pt", False
    imported = CAMPAIGN / "shipped_start.pt"
    subprocess.run([sys.executable, str(KIT / "import_onnx.py"), "--onnx", str(SHIPPED), "--out", str(imported)],
                   check=True)
    return imported, True


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=90.0, help="this session's training budget")
    ap.add_argument("--note", default="", help="what else ran on the machine (goes into sessions.csv)")
    ap.add_argument("--swarmsign-bin", default="",
                    help="the generator binary for the online data (default: target/release, else target/debug); "
                         "a copy keeps a session's data fixed while cargo rebuilds the tree")
    ap.add_argument("--nproc", type=int, default=1,
                    help="train on this many local GPUs (CPU processes without CUDA): train.py under "
                         "`python -m torch.distributed.run --standalone --nproc_per_node N`, the same "
                         "recipe and batch size (the ranks share every batch)")
    ap.add_argument("--status", action="store_true", help="print where the campaign stands, train nothing")
    ap.add_argument("--best-ckpt", action="store_true", help="print the checkpoint to ship, train nothing")
    a = ap.parse_args(argv)
    if a.status:
        print(status())
        return 0
    if a.best_ckpt:
        print(best_checkpoint())
        return 0
    phase = current_phase()
    if phase is None:
        print(f"every phase is trained to its planned epochs: {status()}")
        return 0
    run = CAMPAIGN / PHASES[phase][0]
    run.mkdir(parents=True, exist_ok=True)
    before = trained_epochs(PHASES[phase][0])
    start_from, imported = start_point(phase)
    code = subprocess.run(train_command(phase, a.minutes, start_from, a.swarmsign_bin, a.nproc), cwd=KIT).returncode
    if imported:
        start_from.unlink(missing_ok=True)  # the run's checkpoints hold everything from here on
    if trained_epochs(PHASES[phase][0]) > before:
        row = record_session(phase, before, a.note)
        (CAMPAIGN / "curve.svg").write_text(curve_svg(whole_curve(), read_rows(SESSIONS)))
        print(f"session {row['session']} ({row['phase']}): epochs {row['first_epoch']}-{row['last_epoch']}, "
              f"{row['wall_min']} min, best score {row['best_score']}")
    print(status())
    return code


if __name__ == "__main__":
    sys.exit(main())

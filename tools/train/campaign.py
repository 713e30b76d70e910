"""The decoder campaign (issue 13): one training run, continued session after session.

    cd tools/train
    ../../.venv/bin/python campaign.py --minutes 90 --note "nothing else running"   # train this session
    ../../.venv/bin/python campaign.py --status                                     # where the run stands

The run lives in campaign/run/ (config/campaign.py): ckpt.pt (weights, optimiser, schedule, RNG and
data cursor: what the next session resumes from), best.pt, metrics.csv (the curve over every
session) and train_info.json, all committed. The first session starts from the weights of
models/trajdecoder.onnx (import_onnx.py), every later one from ckpt.pt. `--minutes` is this
session's budget: train.py starts no epoch that would end past it. After the session a row goes to
campaign/sessions.csv (date, epochs, wall minutes, samples/s, hardware, best score, the note: say
what else ran on the machine) and campaign/curve.svg is redrawn (validation score against training
hours, a line at each session's start).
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
RUN = CAMPAIGN / "run"
SESSIONS = CAMPAIGN / "sessions.csv"
CONFIG = KIT / "config" / "campaign.py"
SHIPPED = KIT.parents[1] / "models" / "trajdecoder.onnx"
SESSION_FIELDS = ["session", "date", "first_epoch", "last_epoch", "wall_min", "samples_per_s", "hardware",
                  "best_score", "best_epoch", "last_score", "note"]


def read_rows(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with path.open() as f:
        return list(csv.DictReader(f))


def train_command(minutes: float, start_from: Path | None) -> list[str]:
    """train.py's command line: resume the run, or (first session) start it from `start_from`."""
    init = ["--init_from=resume"] if start_from is None else ["--init_from=finetune", f"--init_ckpt={start_from}"]
    return [sys.executable, str(KIT / "train.py"), str(CONFIG), *init, f"--session_minutes={float(minutes)}"]


def record_session(before: int, note: str) -> dict:
    """Appends this session's row to sessions.csv from the run's metrics and train_info.json."""
    curve = read_rows(RUN / "metrics.csv")
    info = json.loads((RUN / "train_info.json").read_text())
    mine = [r for r in curve if int(r["epoch"]) > before]
    if not mine:
        raise RuntimeError("the session trained no epoch")
    wall_before = float(curve[before - 1]["wall_s"]) if before else 0.0
    best = max(curve, key=lambda r: float(r["score"]))
    row = {"session": len(read_rows(SESSIONS)) + 1, "date": dt.date.today().isoformat(),
           "first_epoch": mine[0]["epoch"], "last_epoch": mine[-1]["epoch"],
           "wall_min": round((float(mine[-1]["wall_s"]) - wall_before) / 60, 1),
           "samples_per_s": round(sum(float(r["samples_per_s"]) for r in mine) / len(mine)),
           "hardware": info.get("hardware", ""), "best_score": round(float(best["score"]), 4),
           "best_epoch": best["epoch"], "last_score": round(float(mine[-1]["score"]), 4), "note": note}
    new = not SESSIONS.exists()
    with SESSIONS.open("a", newline="") as f:
        w = csv.DictWriter(f, fieldnames=SESSION_FIELDS)
        if new:
            w.writeheader()
        w.writerow(row)
    return row


def curve_svg(curve: list[dict], sessions: list[dict], width: int = 640, height: int = 320) -> str:
    """Validation score against training hours, one dashed line where each session began."""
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

    by_epoch = {int(r["epoch"]): float(r["wall_s"]) / 3600 for r in curve}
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
        h = by_epoch.get(int(s["first_epoch"]) - 1, 0.0)
        parts.append(f'<line x1="{x(h):.1f}" y1="{pad}" x2="{x(h):.1f}" y2="{height - pad}" stroke="gray" '
                     f'stroke-dasharray="4 3"/><text x="{x(h) + 3:.1f}" y="{pad + 10}" fill="gray">'
                     f'session {s["session"]}</text>')
    points = " ".join(f"{x(h):.1f},{y(s):.1f}" for h, s in zip(hours, scores))
    parts.append(f'<polyline points="{points}" fill="none" stroke="#1f77b4" stroke-width="1.5"/>')
    parts.append("</svg>")
    return "\n".join(parts) + "\n"


def status() -> str:
    curve, sessions = read_rows(RUN / "metrics.csv"), read_rows(SESSIONS)
    if not curve:
        return "no campaign epoch yet: the first session starts from models/trajdecoder.onnx"
    best = max(curve, key=lambda r: float(r["score"]))
    last = curve[-1]
    return (f"{len(sessions)} session(s), {last['epoch']} epochs, {float(last['wall_s']) / 3600:.2f} h of training; "
            f"last score {float(last['score']):.4f}, best {float(best['score']):.4f} (epoch {best['epoch']}); "
            f"lr {float(last['lr']):.2e}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--minutes", type=float, default=90.0, help="this session's training budget")
    ap.add_argument("--note", default="", help="what else ran on the machine (goes into sessions.csv)")
    ap.add_argument("--status", action="store_true", help="print where the run stands, train nothing")
    a = ap.parse_args(argv)
    if a.status:
        print(status())
        return 0
    RUN.mkdir(parents=True, exist_ok=True)
    before = len(read_rows(RUN / "metrics.csv"))
    start_from = None
    if not (RUN / "ckpt.pt").exists():
        start_from = CAMPAIGN / "shipped_start.pt"
        subprocess.run([sys.executable, str(KIT / "import_onnx.py"), "--onnx", str(SHIPPED), "--out",
                        str(start_from)], check=True)
    code = subprocess.run(train_command(a.minutes, start_from), cwd=KIT).returncode
    if start_from is not None:
        start_from.unlink(missing_ok=True)  # the run's checkpoints hold everything from here on
    if len(read_rows(RUN / "metrics.csv")) > before:
        row = record_session(before, a.note)
        (CAMPAIGN / "curve.svg").write_text(curve_svg(read_rows(RUN / "metrics.csv"), read_rows(SESSIONS)))
        print(f"session {row['session']}: epochs {row['first_epoch']}-{row['last_epoch']}, {row['wall_min']} min, "
              f"best score {row['best_score']}")
    print(status())
    return code


if __name__ == "__main__":
    sys.exit(main())

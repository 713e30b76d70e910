"""The held-out recipe (issue 27): codebook kinemes made the paper's way by another implementation,
read through the receiver's path.

No training set has seen these kinemes: the waypoints are swarmsign's (`swarmsign plan
--waypoints`, the paper's time allocation: segment times proportional to distance), but the
trajectory through them is solved by the PyPI package `minsnap-trajectories` (degree-8
polynomials, its defaults: continuity to acceleration, rest to rest), as the paper did. Our own
generator solves an exact degree-7 minimum-snap problem with jerk pinned at both ends; the
package's path cuts corners differently, and a size reading that rests on our generator's exact
geometry shows it here. `--recipe ours` flies the same messages on our own trajectories
(`swarmsign plan --csv`), through the same pipeline, for the comparison.

Every message of the codebook (every word, level and direction; the sign-free shapes on their
three axes) is flown in turn, each kineme centred 4 m (`--range`) ahead of a receiver and preceded by the
protocol's 2 s transit and 4 s hover and followed by its 1.5 s hover, on a perfect controller (the
path itself), at each duration asked for. The receiver's view is `swarmsign observe` (the
estimator noise the decoder was trained on, seeded) and its decoding `swarmsign listen --replay`
with a copy of the codebook at that duration, scored as the demo scores: a report matches the
kineme it overlaps by more than half of the shorter; exact = word, level and direction.

    .venv/bin/python tools/train/heldout.py --swarmsign target/debug/swarmsign --durations 4,6,8
    .venv/bin/python tools/train/heldout.py --swarmsign BIN --recipe ours --json out/heldout_ours.json
"""
from __future__ import annotations

import argparse
import csv
import json
import re
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[2]
RATE_HZ = 50.0                       # the truth's rate (a dry run's sim_truth.csv is 50 Hz)
TRANSIT_S, HOVER_S, HOVER_AFTER_S = 2.0, 4.0, 1.5
CENTRE = np.array([0.0, 0.0, -1.3])  # NED (m); the receiver is due south of it, at its height
# The receiver looks north: its camera's right is east, down is down, forward is north.
DIRECTIONS_NED = {"right": (0, 1, 0), "left": (0, -1, 0), "up": (0, 0, -1), "down": (0, 0, 1),
                  "toward": (-1, 0, 0), "away": (1, 0, 0)}
SIGN_FREE = {"lemniscate", "lissajous"}  # these carry an axis only (src/kineme/codebook.rs)


def messages(book: dict) -> list[dict]:
    """Every message of the codebook: word, level, direction, and the shape that carries it."""
    out = []
    for shape, word in book["words"].items():
        dirs = ["right", "up", "toward"] if shape in SIGN_FREE else list(DIRECTIONS_NED)
        for level, size in enumerate(book["size"]["levels_m"]):
            for d in dirs:
                out.append({"shape": shape, "size_m": size, "message": {"word": word, "level": level, "direction": d}})
    return out


def plan(binary: Path, shape: str, size: float, direction: str, duration: float, tmp: Path) -> tuple[np.ndarray, np.ndarray]:
    """Our plan of one kineme: its waypoints with their times, and our trajectory (t, x, y, z) at 100 Hz."""
    wp, traj = tmp / "waypoints.csv", tmp / "trajectory.csv"
    normal = ",".join(str(v) for v in DIRECTIONS_NED[direction])
    centre = ",".join(str(v) for v in CENTRE)
    run = subprocess.run([str(binary), "plan", "--shape", shape, "--size", str(size), "--normal", normal,
                          "--duration", str(duration), f"--centre={centre}", "--waypoints", str(wp), "--csv", str(traj)],
                         capture_output=True, text=True)
    if run.returncode not in (0, 2):  # 2: refused as infeasible for a vehicle; the path is still the plan
        raise RuntimeError(f"swarmsign plan {shape} {size} {direction} {duration}: {run.stderr.strip()}")
    waypoints = np.loadtxt(wp, delimiter=",", skiprows=1, ndmin=2)
    trajectory = np.loadtxt(traj, delimiter=",", skiprows=1, usecols=(0, 1, 2, 3), ndmin=2)
    return waypoints, trajectory


def paper_path(waypoints: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The package's degree-8 minimum-snap path through the waypoints at their times, sampled at t."""
    from minsnap_trajectories import Waypoint, compute_trajectory_derivatives, generate_trajectory

    refs = []
    for i, row in enumerate(waypoints):
        ends = i in (0, len(waypoints) - 1)
        zero = np.zeros(3)
        refs.append(Waypoint(time=float(row[0]), position=row[1:4],
                             velocity=zero if ends else None, acceleration=zero if ends else None))
    polys = generate_trajectory(refs, 8)
    return compute_trajectory_derivatives(polys, np.clip(t, waypoints[0, 0], waypoints[-1, 0]), 1)[0]


def min_jerk(p0: np.ndarray, p1: np.ndarray, n: int) -> np.ndarray:
    s = np.linspace(0.0, 1.0, n)[:, None]
    return p0 + (p1 - p0) * (10 * s**3 - 15 * s**4 + 6 * s**5)


def build_truth(binary: Path, msgs: list[dict], duration: float, recipe: str, tmp: Path) -> tuple[np.ndarray, list[dict]]:
    """The transmitter's whole path (t, x, y, z at RATE_HZ) and each kineme's flight times."""
    dt = 1.0 / RATE_HZ
    parts, sent, t0, here = [], [], 0.0, None
    for m in msgs:
        waypoints, ours = plan(binary, m["shape"], m["size_m"], m["message"]["direction"], duration, tmp)
        t = np.arange(0.0, waypoints[-1, 0] + 1e-9, dt)
        if recipe == "paper":
            kineme = paper_path(waypoints, t)
        else:
            kineme = np.stack([np.interp(t, ours[:, 0], ours[:, k]) for k in (1, 2, 3)], axis=1)
        start = kineme[0]
        transit = min_jerk(start if here is None else here, start, int(TRANSIT_S * RATE_HZ))
        hover = np.repeat(start[None], int(HOVER_S * RATE_HZ), axis=0)
        after = np.repeat(kineme[-1][None], int(HOVER_AFTER_S * RATE_HZ), axis=0)
        k0 = t0 + (len(transit) + len(hover)) * dt
        sent.append({"message": m["message"], "shape": m["shape"], "start_s": k0, "end_s": k0 + t[-1]})
        block = np.concatenate([transit, hover, kineme, after])
        parts.append(block)
        t0 += len(block) * dt
        here = kineme[-1]
    path = np.concatenate(parts)
    return np.column_stack([np.arange(len(path)) * dt, path]), sent


def write_truth(path: Path, truth: np.ndarray) -> None:
    """As a dry run writes sim_truth.csv: µs, NED m, attitude held (nose north, away from the receiver)."""
    with path.open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["t_us", "x_m", "y_m", "z_m", "qw", "qx", "qy", "qz"])
        for t, x, y, z in truth:
            w.writerow([int(round(t * 1e6)), f"{x:.5f}", f"{y:.5f}", f"{z:.5f}", 1, 0, 0, 0])


def overlap(a: tuple[float, float], b: tuple[float, float]) -> float:
    shorter = max(min(a[1] - a[0], b[1] - b[0]), 1e-9)
    return (min(a[1], b[1]) - max(a[0], b[0])) / shorter


def score(sent: list[dict], reports: list[dict]) -> dict:
    """The demo's matching; exact, word, level and direction as shares of the kinemes sent."""
    used = [False] * len(reports)
    counts = {"exact": 0, "word": 0, "level": 0, "direction": 0, "found": 0}
    misses = []
    for s in sent:
        for j, r in enumerate(reports):
            if not used[j] and overlap((s["start_s"], s["end_s"]), (r["start_s"], r["end_s"])) > 0.5:
                used[j] = True
                got, want = r.get("meaning") or {}, s["message"]
                counts["found"] += 1
                for k in ("word", "level", "direction"):
                    counts[k] += got.get(k) == want[k]
                counts["exact"] += got == want
                if got != want:
                    misses.append({"sent": want, "shape": s["shape"], "read": got, "size_m": r.get("size_m")})
                break
        else:
            misses.append({"sent": s["message"], "shape": s["shape"], "read": None})
    n = len(sent)
    out = {f"{k} %": 100.0 * v / n for k, v in counts.items()}
    out.update(kinemes=n, spurious=used.count(False), misses=misses)
    return out


def evaluate(binary: Path, model: Path, book_path: Path, duration: float, recipe: str, seed: int,
             limit: int | None = None, hold_s: float = 0.0, range_m: float = 4.0) -> dict:
    book = tomllib.loads(book_path.read_text())
    msgs = messages(book)[:limit] if limit else messages(book)
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        truth, sent = build_truth(binary, msgs, duration, recipe, tmp)
        write_truth(tmp / "truth.csv", truth)
        facing = ",".join(str(v) for v in CENTRE)
        receiver = ",".join(str(v) for v in CENTRE - np.array([range_m, 0.0, 0.0]))
        subprocess.run([str(binary), "observe", "--truth", str(tmp / "truth.csv"), f"--receiver={receiver}",
                        f"--facing={facing}", "--seed", str(seed), "--out", str(tmp / "poses.csv")],
                       check=True, capture_output=True)
        text = re.sub(r"(?m)^duration_s = .*$", f"duration_s = {duration}", book_path.read_text())
        (tmp / "codebook.toml").write_text(text)
        run = subprocess.run([str(binary), "listen", "--replay", str(tmp / "poses.csv"), "--model", str(model),
                              "--codebook", str(tmp / "codebook.toml"), "--hold", str(hold_s), "--log", "error"],
                             capture_output=True, text=True, check=True)
    reports = [json.loads(line) for line in run.stdout.splitlines() if line.startswith("{")]
    return {"duration_s": duration, "recipe": recipe, "range_m": range_m, **score(sent, reports)}


def table(rows: list[dict]) -> str:
    lines = ["| recipe | T_exec (s) | kinemes | exact % | word % | level % | direction % | found % | spurious |",
             "| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |"]
    for r in rows:
        lines.append(f"| {r['recipe']} | {r['duration_s']:g} | {r['kinemes']} | {r['exact %']:.1f} | {r['word %']:.1f} | "
                     f"{r['level %']:.1f} | {r['direction %']:.1f} | {r['found %']:.1f} | {r['spurious']} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--swarmsign", type=Path, required=True, help="the swarmsign binary")
    ap.add_argument("--model", type=Path, default=ROOT / "models/trajdecoder.onnx")
    ap.add_argument("--codebook", type=Path, default=ROOT / "configs/codebook.toml")
    ap.add_argument("--durations", default="8", help="kineme durations T_exec (s), comma separated")
    ap.add_argument("--recipe", choices=["paper", "ours"], action="append",
                    help="paper: the package's degree-8 paths (the held-out recipe); ours: our own plans (repeatable; default paper)")
    ap.add_argument("--seed", type=int, default=1, help="seed of the receiver's estimator noise")
    ap.add_argument("--limit", type=int, help="only the first N messages (a quick check)")
    ap.add_argument("--range", type=float, default=4.0, help="the receiver's distance from the kinemes' centre (m)")
    ap.add_argument("--hold", type=float, default=0.0, help="the listener's --hold (s): wait for a surer sighting")
    ap.add_argument("--json", type=Path, help="also write every figure and every miss here")
    a = ap.parse_args(argv)
    try:
        durations = [float(x) for x in a.durations.split(",")]
    except ValueError:
        ap.error(f"--durations: not numbers: {a.durations!r}")
    if any(not 2.0 <= d <= 12.0 for d in durations):
        ap.error("--durations must lie in [2, 12] s (the decoder's window is 12 s)")
    if not 1.0 <= a.range <= 30.0:
        ap.error("--range must lie in [1, 30] m")
    rows = []
    for recipe in a.recipe or ["paper"]:
        for d in durations:
            r = evaluate(a.swarmsign, a.model, a.codebook, d, recipe, a.seed, a.limit, a.hold, a.range)
            print(f"{recipe} T_exec {d:g} s: exact {r['exact %']:.1f} %, word {r['word %']:.1f} %, level "
                  f"{r['level %']:.1f} %, direction {r['direction %']:.1f} %, {r['spurious']} spurious", file=sys.stderr)
            rows.append(r)
    print(table(rows))
    if a.json:
        a.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Do the messages a flight flew read back? For each message step of a `swarmsign fly` flight,
its receiver (where the script put it, facing the kineme) observes the vehicle's true path with
the estimator noise the decoder was trained on (`swarmsign observe`), the live receiver decodes
that (`swarmsign listen --replay`), and the reading whose span overlaps the kineme's (from the
flight's segments.csv) by more than half is compared with what the step meant to say: exact
(word, level and direction), and each of the three alone. Readings of a receiver that overlap
no kineme count as spurious; the other steps' kinemes are not its to read and are ignored.

The true path: a dry run's sim_truth.csv, or a SITL flight folder of acceptance.py (the
simulator's ground truth in the recorder's gcs.tlog: PX4 SIH HIL_STATE_QUATERNION, ArduPilot
SIM_STATE). A SITL's truth is in a frame of its own; it is moved onto the setpoints' frame by
the mean offset between the two while the companion was in control (which also removes the
flight's mean tracking offset, a few centimetres).

  python tools/sitl/readback.py /work/sitl/runs/px4-7/readback-vision        # a SITL flight
  python tools/sitl/readback.py out/flight --swarmsign target/debug/swarmsign  # a dry run
  python tools/sitl/readback.py FLIGHT --distortion residual                    # what misreads it

`--distortion` tells which part of what the autopilot did to a kineme makes its misreading: inside
each kineme (and a second either side) the true path is replaced, along the plan's principal axes
(two in its plane, its normal), by a part of it: `plan` the setpoints as streamed, each axis late by
its best lag; `lag-gain` the plan as a linear per-axis response flies it (the lag, gain and offset
per axis that fit the path best); `residual` the lagged plan plus what that fit leaves (the stray,
in and out of the plane); `in-plane` the path as flown with the plan's normal coordinate;
`out-of-plane` the lagged plan in the plane with the path's normal coordinate. `as-flown` (the
default) reads the path itself.
"""
from __future__ import annotations

import argparse
import csv
import json
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from acceptance import REPO, read_tlog_setpoints  # noqa: E402
from response import control_window, fit_axis, truth_from_gcs_tlog  # noqa: E402

# A message step as flight.txt prints it (the route's description).
MESSAGE_LINE = re.compile(
    r'step (\d+): message "(\S+) (\d+) (\S+)" = .*? for the receiver at '
    r'\[(-?[\d.]+), (-?[\d.]+), (-?[\d.]+)\] m NED')
TRUTH_HEADER = "t_us,x_m,y_m,z_m,qw,qx,qy,qz"
DISTORTIONS = ("as-flown", "plan", "lag-gain", "residual", "in-plane", "out-of-plane")
# A kineme's path is replaced from this long before it to this long after it (s), blended in and
# out over BLEND_S so that the hovers around it join without a step.
MARGIN_S, BLEND_S = 1.0, 0.5


def log_dir(folder: Path) -> Path:
    return folder / "log" if (folder / "log").is_dir() else folder


def messages(folder: Path) -> list[dict]:
    """The flight's message steps: what each meant and where its receiver was."""
    text = (log_dir(folder) / "flight.txt").read_text()
    out = {}
    for m in MESSAGE_LINE.finditer(text):
        step = int(m.group(1))
        out[step] = {"step": step, "word": m.group(2), "level": int(m.group(3)), "direction": m.group(4),
                     "receiver": [float(m.group(i)) for i in (5, 6, 7)]}
    return [out[k] for k in sorted(out)]


def kineme_windows(folder: Path) -> dict[int, tuple[float, float]]:
    """When each step's kineme was flown (tlog clock, s)."""
    with open(log_dir(folder) / "segments.csv") as f:
        return {int(r["step"]): (float(r["start_unix_s"]), float(r["end_unix_s"]))
                for r in csv.DictReader(f) if r["segment"].startswith("kineme")}


def sitl_truth(folder: Path) -> np.ndarray:
    """(t_us, n, e, d, qw, qx, qy, qz) of the simulator's truth, in the setpoints' frame."""
    truth = truth_from_gcs_tlog(folder / "gcs.tlog")
    flight = log_dir(folder) / "flight.tlog"
    window = control_window(flight)
    if window is None:
        raise SystemExit(f"{folder}: the autopilot never followed the companion")
    sp = np.array([r for r in read_tlog_setpoints(flight) if window[0] <= r[0] <= window[1]])
    at_sp = np.column_stack([np.interp(sp[:, 0], truth[:, 0], truth[:, i]) for i in (1, 2, 3)])
    truth[:, 1:4] += (sp[:, 1:4] - at_sp).mean(axis=0)
    truth[:, 0] = np.round(truth[:, 0] * 1e6)
    return truth


def axis_parts(t: np.ndarray, y: np.ndarray, sp_t: np.ndarray, sp_y: np.ndarray):
    """One axis of a path `y` (at times `t`) against the plan `sp_y` (at `sp_t`): the plan late by
    the lag that fits best (response.fit_axis), moved onto the path's mean, and the plan as that
    lag, gain and an offset fly it."""
    inside = (sp_t >= t[0] + 0.2) & (sp_t <= t[-1] - 1.0)  # fit_axis shifts by -0.2 to 1.0 s
    fit = fit_axis(sp_t[inside], sp_y[inside], t, y)
    s = np.interp(t - fit["lag_s"], sp_t, sp_y)
    gained = fit["gain"] * s
    return s + (y - s).mean(), gained + (y - gained).mean()


def distort(path: np.ndarray, setpoints: np.ndarray, kinemes: dict, kind: str) -> np.ndarray:
    """`path` (t_us, n, e, d, q...) with each kineme's stretch replaced by the part `kind` of it
    (DISTORTIONS); `setpoints` (t_s, n, e, d) as streamed; `kinemes` step -> (start_s, end_s)."""
    out = path.copy()
    if kind == "as-flown":
        return out
    t = path[:, 0] * 1e-6
    for start, end in kinemes.values():
        near = (t >= start - MARGIN_S) & (t <= end + MARGIN_S)
        during = (setpoints[:, 0] >= start) & (setpoints[:, 0] <= end)
        if near.sum() < 2 or during.sum() < 3:
            continue
        centre = setpoints[during, 1:4].mean(axis=0)
        _, _, axes = np.linalg.svd(setpoints[during, 1:4] - centre)  # rows: in-plane, in-plane, normal
        flown = (path[near, 1:4] - centre) @ axes.T
        plan = (setpoints[:, 1:4] - centre) @ axes.T
        new = flown.copy()
        for k in range(3):
            lagged, fitted = axis_parts(t[near], flown[:, k], setpoints[:, 0], plan[:, k])
            in_plane = k < 2
            new[:, k] = {"plan": lagged, "lag-gain": fitted, "residual": lagged + flown[:, k] - fitted,
                         "in-plane": flown[:, k] if in_plane else lagged,
                         "out-of-plane": lagged if in_plane else flown[:, k]}[kind]
        tn = t[near]
        w = np.clip((tn - (start - MARGIN_S)) / BLEND_S, 0, 1) * np.clip(((end + MARGIN_S) - tn) / BLEND_S, 0, 1)
        out[near, 1:4] = (w[:, None] * (new @ axes + centre)) + ((1 - w[:, None]) * path[near, 1:4])
    return out


def write_truth(t: np.ndarray, path: Path) -> Path:
    """(t_us, n, e, d, qw, qx, qy, qz) rows as `swarmsign observe` reads them."""
    with open(path, "w") as f:
        f.write(TRUTH_HEADER + "\n")
        last = -1
        for r in t:
            if int(r[0]) <= last:
                continue  # two samples in one microsecond: keep the first
            last = int(r[0])
            f.write(f"{last}," + ",".join(f"{v:.5f}" for v in r[1:]) + "\n")
    return path


def truth_csv(folder: Path, scratch: Path, distortion: str = "as-flown") -> Path:
    """The true path as `swarmsign observe` reads it, with `distortion` (DISTORTIONS) applied."""
    dry = log_dir(folder) / "sim_truth.csv"
    if dry.exists() and distortion == "as-flown":
        return dry
    t = np.loadtxt(dry, delimiter=",", skiprows=1) if dry.exists() else sitl_truth(folder)
    if distortion != "as-flown":
        flight = log_dir(folder) / "flight.tlog"
        setpoints = np.array([r[:4] for r in read_tlog_setpoints(flight)])
        t = distort(t, setpoints, kineme_windows(folder), distortion)
    return write_truth(t, scratch / "truth.csv")


def read_back(swarmsign: str, truth: Path, path: np.ndarray, msg: dict, kinemes: dict, seed: int,
              scratch: Path, model: Path | None = None, codebook: Path | None = None) -> dict:
    """One step's receiver observes and decodes the flight (`truth`, the file, holding `path`);
    its reading of the step's kineme."""
    poses = scratch / f"poses-{msg['step']}.csv"
    n, e, d = msg["receiver"]
    # The receiver faces the middle of the kineme as it was flown.
    mine = kinemes[msg["step"]]
    during = path[(path[:, 0] * 1e-6 >= mine[0]) & (path[:, 0] * 1e-6 <= mine[1]), 1:4]
    fn, fe, fd = (during.min(axis=0) + during.max(axis=0)) / 2
    subprocess.run([swarmsign, "observe", "--truth", str(truth), f"--receiver={n},{e},{d}",
                    f"--facing={fn:.3f},{fe:.3f},{fd:.3f}", "--seed", str(seed), "--out", str(poses)],
                   cwd=REPO, check=True, capture_output=True, text=True)
    listen = [swarmsign, "listen", "--replay", str(poses)] + (["--model", str(model)] if model else []) \
        + (["--codebook", str(codebook)] if codebook else [])
    out = subprocess.run(listen, cwd=REPO, check=True, capture_output=True, text=True).stdout
    reports = [json.loads(line) for line in out.splitlines() if line.startswith("{")]

    def overlap(a, b):
        return (min(a[1], b[1]) - max(a[0], b[0])) / max(min(a[1] - a[0], b[1] - b[0]), 1e-9)

    reading = next((r for r in reports if overlap(mine, (r["start_s"], r["end_s"])) > 0.5), None)
    others = [w for s, w in kinemes.items() if s != msg["step"]]
    spurious = sum(1 for r in reports if r is not reading
                   and not any(overlap(w, (r["start_s"], r["end_s"])) > 0.5 for w in others))
    got = (reading or {}).get("meaning") or {}
    res = {**msg, "read": got or None, "size_m": (reading or {}).get("size_m"),
           "class": (reading or {}).get("class_name"), "spurious": spurious}
    for key in ("word", "level", "direction"):
        res[f"{key}_ok"] = got.get(key) == msg[key]
    res["exact"] = res["word_ok"] and res["level_ok"] and res["direction_ok"]
    return res


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+", type=Path, help="flight folders (SITL) or dry-run log folders")
    ap.add_argument("--swarmsign", default=str(REPO / "target/debug/swarmsign"), help="the binary")
    ap.add_argument("--seed", type=int, default=1, help="first noise seed (one per step after it)")
    ap.add_argument("--json", type=Path, help="also write every reading here")
    ap.add_argument("--model", type=Path, help="the decoder (ONNX) to read with; default the shipped one")
    ap.add_argument("--codebook", type=Path,
                    help="the codebook the flight's script flew (its flight.codebook); default the shipped one")
    ap.add_argument("--distortion", choices=DISTORTIONS, default="as-flown",
                    help="read a part of what was flown instead (see above); default the path as flown")
    args = ap.parse_args()
    results = []
    with tempfile.TemporaryDirectory() as d:
        for folder in args.folders:
            scratch = Path(d) / str(len(results))
            scratch.mkdir()
            truth = truth_csv(folder, scratch, args.distortion)
            path = np.loadtxt(truth, delimiter=",", skiprows=1)
            kinemes = kineme_windows(folder)
            for k, msg in enumerate(messages(folder)):
                if msg["step"] not in kinemes:
                    print(f"{folder}: step {msg['step']} was not flown to its end", file=sys.stderr)
                    continue
                r = read_back(args.swarmsign, truth, path, msg, kinemes, args.seed + k, scratch,
                              args.model.resolve() if args.model else None,
                              args.codebook.resolve() if args.codebook else None)
                r["flight"] = str(folder)
                results.append(r)
    print("| flight | step | sent | read | size (m) | exact | spurious |")
    print("|---|---:|---|---|---:|---|---:|")
    for r in results:
        read = r["read"]
        said = f"{read['word']} {read['level']} {read['direction']}" if read else "-"
        size = f"{r['size_m']:.2f}" if r["size_m"] is not None else "-"
        print(f"| {Path(r['flight']).name} | {r['step']} | {r['word']} {r['level']} {r['direction']} | {said} "
              f"| {size} | {'yes' if r['exact'] else 'no'} | {r['spurious']} |")
    n = len(results)
    if n:
        pct = {k: 100.0 * sum(r[k] for r in results) / n for k in ("exact", "word_ok", "level_ok", "direction_ok")}
        print(f"\n{n} messages ({args.distortion}): exact {pct['exact']:.0f} %, word {pct['word_ok']:.0f} %, level "
              f"{pct['level_ok']:.0f} %, direction {pct['direction_ok']:.0f} %; "
              f"{sum(r['spurious'] for r in results)} spurious readings")
    if args.json:
        args.json.write_text(json.dumps(results, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""Cut a SITL flight's kinemes into a fixture for the simulated autopilot's fidelity test.

For each kineme of a `swarmsign fly` flight flown by acceptance.py (its segments.csv), this
writes the setpoints swarmsign streamed (position, velocity and acceleration, as sent) and the
simulator's ground truth, from `--before` seconds ahead of the kineme to `--after` seconds past
its end, times relative to the kineme's start. The truth is moved onto the setpoints' frame by
the mean offset over the whole flight, as readback.py does. tests/sim_fidelity.rs feeds the same
setpoints to the simulated autopilot's vehicle and compares what it flies with what the firmware
flew.

  python tools/sitl/response_fixture.py /work/sitl/runs/ap-rb-asplanned/readback-vision \
      --out tests/data/sitl/ardupilot-4.5.7-kinemes.csv
"""
from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np
from pymavlink import mavutil

sys.path.insert(0, str(Path(__file__).resolve().parent))
from readback import log_dir  # noqa: E402
from response import control_window, truth_from_gcs_tlog  # noqa: E402

HEADER = ["kineme", "source", "t_s", "x_m", "y_m", "z_m", "vx", "vy", "vz", "ax", "ay", "az"]
# Truth is kept at about this rate (Hz): the test compares extents and tracking, not vibration.
TRUTH_HZ = 25.0


def setpoints(flight: Path) -> np.ndarray:
    """(t, x, y, z, vx, vy, vz, afx, afy, afz) of every position setpoint in the tlog."""
    m = mavutil.mavlink_connection(str(flight), dialect="ardupilotmega")
    rows = []
    while (msg := m.recv_match(type="SET_POSITION_TARGET_LOCAL_NED")) is not None:
        if msg.type_mask & 0x7:
            continue  # no position: not a kineme's setpoint
        # a field the type_mask ignores counts as zero, as the firmware takes it
        vel = (0.0, 0.0, 0.0) if msg.type_mask & 0x38 else (msg.vx, msg.vy, msg.vz)
        acc = (0.0, 0.0, 0.0) if msg.type_mask & 0x1C0 else (msg.afx, msg.afy, msg.afz)
        rows.append((msg._timestamp, msg.x, msg.y, msg.z, *vel, *acc))
    return np.array(rows)


def kinemes(folder: Path) -> list[tuple[str, float, float]]:
    """(label, start, end) of each kineme the flight flew (wall clock, s)."""
    with open(log_dir(folder) / "segments.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["segment"].startswith("kineme")]
    out = []
    for r in rows:
        start, end = float(r["start_unix_s"]), float(r["end_unix_s"])
        # "lissajous 0.45 8.10": the shape, its size (m) and how long it was flown (s)
        shape_size = r["segment"].removeprefix("kineme ").removesuffix(" m")
        out.append((f"{shape_size} {end - start:.2f}", start, end))
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("folder", type=Path, help="an acceptance.py flight folder (holds gcs.tlog and log/)")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--before", type=float, default=1.0, help="seconds of hover before each kineme")
    ap.add_argument("--after", type=float, default=1.5, help="seconds after each kineme")
    args = ap.parse_args()

    flight = log_dir(args.folder) / "flight.tlog"
    window = control_window(flight)
    if window is None:
        raise SystemExit(f"{args.folder}: the autopilot never followed the companion")
    sp = setpoints(flight)
    sp = sp[(sp[:, 0] >= window[0]) & (sp[:, 0] <= window[1])]
    truth = truth_from_gcs_tlog(args.folder / "gcs.tlog")[:, :4]
    at_sp = np.column_stack([np.interp(sp[:, 0], truth[:, 0], truth[:, i]) for i in (1, 2, 3)])
    truth[:, 1:4] += (sp[:, 1:4] - at_sp).mean(axis=0)

    args.out.parent.mkdir(parents=True, exist_ok=True)
    with open(args.out, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(HEADER)
        for name, start, end in kinemes(args.folder):
            a, b = start - args.before, end + args.after
            for r in sp[(sp[:, 0] >= a) & (sp[:, 0] <= b)]:
                w.writerow([name, "setpoint", f"{r[0] - start:.3f}", *(f"{v:.4f}" for v in r[1:])])
            keep = truth[(truth[:, 0] >= a) & (truth[:, 0] <= b)]
            stride = max(1, round(len(keep) / ((b - a) * TRUTH_HZ)))
            for r in keep[::stride]:
                w.writerow([name, "truth", f"{r[0] - start:.3f}", *(f"{v:.4f}" for v in r[1:4]), *[""] * 6])
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

#!/usr/bin/env python3
"""How an autopilot followed swarmsign's setpoints, axis by axis: for each of north, east and down,
the time shift `lag_s` and the gain `gain` that best map the setpoint onto the true path
(truth(t + lag) ~ gain * setpoint(t) + offset, least squares, lag in -0.2..1.0 s), what remains
(`resid_m`, RMS), and the 3D RMS against the setpoint at the same instant (`rms_m`). A gain above 1
is a vehicle that flies kinemes larger than planned (overshoot), below 1 one that cuts them.

Works on an acceptance.py flight folder (setpoints from log/flight.tlog, truth from the recorder's
gcs.tlog: PX4 SIH HIL_STATE_QUATERNION, ArduPilot SIM_STATE) and on a dry run's log folder
(flight.tlog and sim_truth.csv), so that the simulated autopilot and the firmware are measured
the same way.

  python tools/sitl/response.py /work/sitl/runs/px4-5/vision-vision DRY_RUN_LOG_DIR
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from acceptance import read_tlog_setpoints  # noqa: E402
from pymavlink import mavutil  # noqa: E402

# The autopilot follows the companion: PX4 OFFBOARD is main mode 6 (bits 16-23); ArduCopter GUIDED 4.
IN_CONTROL = {3: lambda cm: cm == 4, 12: lambda cm: (cm >> 16) & 0xFF == 6}
AXES = ("north", "east", "down")
EARTH_M_PER_DEG = 6378137.0 * math.pi / 180.0


def control_window(tlog: Path) -> tuple[float, float] | None:
    """First to last autopilot heartbeat showing it armed and following the companion."""
    m = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    times = []
    while (hb := m.recv_match(type="HEARTBEAT")) is not None:
        rule = IN_CONTROL.get(hb.autopilot)
        if hb.get_srcComponent() == 1 and hb.base_mode & 0x80 and rule and rule(hb.custom_mode):
            times.append(hb._timestamp)
    return (times[0], times[-1]) if times else None


def truth_from_gcs_tlog(tlog: Path) -> np.ndarray:
    """(t, n, e, d, qw, qx, qy, qz) from the simulator's ground truth: NED about its first sample
    (m), attitude body FRD to NED."""
    m = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    rows = []
    while (msg := m.recv_match(type=["HIL_STATE_QUATERNION", "SIM_STATE"])) is not None:
        if msg.get_type() == "SIM_STATE":
            lat, lon, alt = msg.lat_int * 1e-7, msg.lon_int * 1e-7, msg.alt
            q = (msg.q1, msg.q2, msg.q3, msg.q4)
        else:
            lat, lon, alt = msg.lat * 1e-7, msg.lon * 1e-7, msg.alt * 1e-3
            q = tuple(msg.attitude_quaternion)
        rows.append((msg._timestamp, lat, lon, alt, *q))
    a = np.array(rows)
    lat0, lon0, alt0 = a[0, 1:4]
    n = (a[:, 1] - lat0) * EARTH_M_PER_DEG
    e = (a[:, 2] - lon0) * EARTH_M_PER_DEG * math.cos(math.radians(lat0))
    return np.column_stack([a[:, 0], n, e, -(a[:, 3] - alt0), a[:, 4:8]])


def load(folder: Path) -> tuple[np.ndarray, np.ndarray]:
    """Setpoints in control and the truth, both (t, n, e, d) on the wall clock."""
    flight = folder / "log" / "flight.tlog" if (folder / "log").is_dir() else folder / "flight.tlog"
    window = control_window(flight)
    if window is None:
        raise SystemExit(f"{folder}: the autopilot never followed the companion")
    sp = np.array([r for r in read_tlog_setpoints(flight) if window[0] <= r[0] <= window[1]])
    if (folder / "sim_truth.csv").exists():
        truth = np.loadtxt(folder / "sim_truth.csv", delimiter=",", skiprows=1)[:, :4]
        truth[:, 0] *= 1e-6
    else:
        truth = truth_from_gcs_tlog(folder / "gcs.tlog")[:, :4]
    return sp, truth


def fit_axis(t: np.ndarray, sp: np.ndarray, tt: np.ndarray, tv: np.ndarray) -> dict:
    """The lag and gain that best map one setpoint axis onto the truth."""
    best = None
    for lag in np.arange(-0.2, 1.0001, 0.01):
        y = np.interp(t + lag, tt, tv)
        A = np.column_stack([sp, np.ones_like(sp)])
        (g, c), *_ = np.linalg.lstsq(A, y, rcond=None)
        r = float(np.sqrt(np.mean((y - g * sp - c) ** 2)))
        if best is None or r < best["resid_m"]:
            best = {"lag_s": round(float(lag), 2), "gain": float(g), "resid_m": r}
    best["span_m"] = float(sp.max() - sp.min())
    return best


def measure(folder: Path) -> dict:
    sp, truth = load(folder)
    t = sp[:, 0]
    keep = (t > truth[0, 0] + 1.0) & (t < truth[-1, 0] - 1.0)
    sp, t = sp[keep], t[keep]
    # The truth's frame differs from the setpoints' by a constant (where each put its origin):
    # remove the mean offset so that only how the vehicle followed remains.
    same_t = np.column_stack([np.interp(t, truth[:, 0], truth[:, i]) for i in (1, 2, 3)])
    offset = (same_t - sp[:, 1:4]).mean(axis=0)
    err = np.linalg.norm(same_t - offset - sp[:, 1:4], axis=1)
    out = {"folder": str(folder), "setpoints": int(len(sp)), "rms_m": float(np.sqrt(np.mean(err ** 2))),
           "max_m": float(err.max())}
    for i, axis in enumerate(AXES):
        out[axis] = fit_axis(t, sp[:, 1 + i], truth[:, 0], truth[:, 1 + i])
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("folders", nargs="+", type=Path)
    ap.add_argument("--json", action="store_true", help="print JSON instead of a table")
    args = ap.parse_args()
    results = [measure(f) for f in args.folders]
    if args.json:
        print(json.dumps(results, indent=1))
        return 0
    print("| flight | RMS (m) | max (m) | " + " | ".join(f"{a} lag (s) / gain / resid (m)" for a in AXES) + " |")
    print("|---|---:|---:|" + "---|" * len(AXES))
    for r in results:
        cells = [f"{r[a]['lag_s']:.2f} / {r[a]['gain']:.2f} / {r[a]['resid_m']:.3f}" for a in AXES]
        print(f"| {r['folder']} | {r['rms_m']:.3f} | {r['max_m']:.3f} | " + " | ".join(cells) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

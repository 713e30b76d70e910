#!/usr/bin/env python3
"""The simulated autopilot against the firmware: fly the same scripts as `swarmsign fly --dry-run`
(lockstep, the shipped firmware parameters applied) and measure tracking exactly as
`acceptance.py` measures a SITL flight: the setpoints the companion sent (flight.tlog) against
the true path (the dry run's sim_truth.csv), while the autopilot was armed and in OFFBOARD /
GUIDED; RMS and max at the same instant, the lag (the time shift of least RMS, -1..+1 s) and the
RMS at that lag. With `--sitl FILE.json` (acceptance.py's output) it prints the firmware's
figures for the same flights beside them, and their ratio.

Examples (from the repository root):
  python tools/sitl/sim_compare.py --flavour ardupilot --sitl docs/sitl/ardupilot-4.5.7.json
  python tools/sitl/sim_compare.py --flavour px4 --scripts configs/scripts/one_square.toml
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from acceptance import REPO, read_tlog_setpoints, shift_rms  # noqa: E402
from pymavlink import mavutil  # noqa: E402

# Companion control: PX4 OFFBOARD is main mode 6 (bits 16-23); ArduCopter GUIDED is 4.
CONTROL = {"px4": lambda cm: (cm >> 16) & 0xFF == 6, "ardupilot": lambda cm: cm == 4}
# The acceptance flights whose scripts a dry run can fly, by the name acceptance.py gives them
# ("vision" is messages.toml on the bridge; the dry run's estimate is mocap-grade either way).
FLIGHTS = {
    "one_square": "configs/scripts/one_square.toml",
    "messages": "configs/scripts/messages.toml",
    "vision": "configs/scripts/messages.toml",
}


def control_window(tlog: Path, flavour: str) -> tuple[float, float] | None:
    """First to last autopilot HEARTBEAT in the tlog that shows it armed in companion control."""
    m = mavutil.mavlink_connection(str(tlog), dialect="ardupilotmega")
    times = []
    while (hb := m.recv_match(type="HEARTBEAT")) is not None:
        armed = hb.base_mode & 0x80
        if hb.get_srcComponent() == 1 and armed and CONTROL[flavour](hb.custom_mode):
            times.append(hb._timestamp)
    return (times[0], times[-1]) if times else None


def measure(flavour: str, script: str, swarmsign: str) -> dict:
    """Flies `script` in a dry run and measures it."""
    with tempfile.TemporaryDirectory() as d:
        out = subprocess.run(
            [swarmsign, "fly", "--dry-run", "--flavour", flavour, script, "--log-dir", d],
            cwd=REPO, capture_output=True, text=True)
        if out.returncode != 0:
            return {"error": f"exit {out.returncode}: {out.stderr.strip()[-300:]}"}
        window = control_window(Path(d) / "flight.tlog", flavour)
        if window is None:
            return {"error": "never in companion control"}
        sp = np.array([r for r in read_tlog_setpoints(Path(d) / "flight.tlog")
                       if window[0] <= r[0] <= window[1]])
        truth = np.loadtxt(Path(d) / "sim_truth.csv", delimiter=",", skiprows=1)
        truth[:, 0] *= 1e-6  # µs -> s, the tlog's clock
        return shift_rms(sp, truth)


def firmware_figures(path: Path, estimate: str | None) -> dict:
    """acceptance.py's tracking figures by flight name, of the flights on `estimate` (gnss or
    vision; any when None)."""
    data = json.loads(path.read_text())
    return {r["flight"]: r.get("tracking", {}) for r in data["results"]
            if estimate in (None, r.get("estimate"))}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--flavour", choices=["px4", "ardupilot"], required=True)
    ap.add_argument("--swarmsign", default=str(REPO / "target/debug/swarmsign"), help="the binary")
    ap.add_argument("--sitl", type=Path, help="acceptance.py's JSON for the same firmware")
    ap.add_argument("--estimate", choices=["gnss", "vision"], help="compare with the SITL flights on this estimate only")
    ap.add_argument("--flights", default=",".join(FLIGHTS), help="comma-separated: " + ", ".join(FLIGHTS))
    args = ap.parse_args()
    fw = firmware_figures(args.sitl, args.estimate) if args.sitl else {}
    keys = ["rms_truth_m", "max_truth_m", "lag_s", "rms_best_lag_m"]
    print(f"| flight | source | {' | '.join(keys)} |")
    print("|---|---|" + "---|" * len(keys))
    for name in args.flights.split(","):
        sim = measure(args.flavour, FLIGHTS[name], args.swarmsign)
        rows = [("sim", sim)]
        if name in fw:
            rows.append(("firmware", fw[name]))
        for label, r in rows:
            if "error" in r:
                print(f"| {name} | {label} | {r['error']} |")
                continue
            print(f"| {name} | {label} | " + " | ".join(f"{r.get(k, float('nan')):.3f}" for k in keys) + " |")
        if name in fw and "error" not in sim and all(k in fw[name] for k in keys):
            ratio = [sim[k] / fw[name][k] if fw[name][k] else float("nan") for k in keys]
            print(f"| {name} | sim / firmware | " + " | ".join(f"{x:.2f}" for x in ratio) + " |")
    return 0


if __name__ == "__main__":
    sys.exit(main())

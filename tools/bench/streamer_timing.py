"""Streamer timing benchmark: a long offboard flight against `swarmsign sim` (a separate process)
while another process keeps the other core busy. Prints the setpoint period jitter (p50, p99, max),
missed and bunched ticks (from the flight summary), and the companion's CPU use and memory while
streaming (from /proc).

    cargo build --release
    .venv/bin/python tools/bench/streamer_timing.py --swarmsign target/release/swarmsign --hover 60

Targets (issue 7): p99 jitter < 2 ms, 0 bunched ticks, < 2 % of one core, < 30 MB RSS.
"""

import argparse
import os
import re
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

SCRIPT = """
[flight]
name = "streamer timing"
params = "skip"
[[step]]
type = "takeoff"
alt_m = 1.2
[[step]]
type = "hover"
duration_s = {hover}
"""


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    ticks = os.sysconf("SC_CLK_TCK")
    return (int(fields[11]) + int(fields[12])) / ticks  # utime + stime


def rss_mb(pid: int) -> float:
    m = re.search(r"VmRSS:\s+(\d+) kB", Path(f"/proc/{pid}/status").read_text())
    return int(m.group(1)) / 1024 if m else float("nan")


def busy_other_core() -> subprocess.Popen:
    code = "import os\nos.sched_setaffinity(0, {os.cpu_count() - 1})\nwhile True: pass\n"
    return subprocess.Popen([sys.executable, "-c", code])


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--swarmsign", required=True, help="swarmsign binary (release build)")
    ap.add_argument("--hover", type=float, default=60.0, help="seconds of streaming in offboard")
    args = ap.parse_args()

    port = free_port()
    work = Path(tempfile.mkdtemp())
    script = work / "timing.toml"
    script.write_text(SCRIPT.format(hover=args.hover))
    sim = subprocess.Popen([args.swarmsign, "sim", "--listen", f"udpin:127.0.0.1:{port}", "--flavour", "px4"],
                           stderr=subprocess.DEVNULL)
    busy = busy_other_core()
    time.sleep(0.5)
    fly = subprocess.Popen(["taskset", "-c", "0", args.swarmsign, "fly", "--connect", f"udpout:127.0.0.1:{port}",
                            str(script), "--log-dir", str(work / "log")], stdout=subprocess.PIPE, text=True)
    # Sample CPU and memory over the middle of the hover (takeoff and landing excluded).
    time.sleep(8.0 + 0.2 * args.hover)
    c0, t0 = cpu_seconds(fly.pid), time.monotonic()
    rss = [rss_mb(fly.pid)]
    while time.monotonic() - t0 < 0.6 * args.hover:
        time.sleep(1.0)
        rss.append(rss_mb(fly.pid))
    c1, t1 = cpu_seconds(fly.pid), time.monotonic()
    out, _ = fly.communicate(timeout=120)
    busy.kill()
    sim.kill()
    print(out)
    cpu_pct = 100.0 * (c1 - c0) / (t1 - t0)
    print(f"companion while streaming: {cpu_pct:.2f} % of one core, RSS max {max(rss):.1f} MB "
          f"(over {t1 - t0:.0f} s, other core busy)")
    timing = re.search(r"jitter p50 ([\d.]+) ms, p99 ([\d.]+) ms, max ([\d.]+) ms, missed ticks (\d+), bunched (\d+)", out)
    if not timing or fly.returncode != 0:
        print("the flight did not complete", file=sys.stderr)
        return 1
    p99, bunched = float(timing.group(2)), int(timing.group(5))
    ok = p99 < 2.0 and bunched == 0 and cpu_pct < 2.0 and max(rss) < 30.0
    print("targets (p99 < 2 ms, 0 bunched, < 2 % CPU, < 30 MB):", "met" if ok else "NOT met")
    return 0


if __name__ == "__main__":
    sys.exit(main())

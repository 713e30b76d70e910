#!/usr/bin/env bash
# Frames to poses (issue 28): the AprilTag detector and pose solver on rendered 640x480 frames,
# one thread, at each decimation of its quad search, side by side in one run: frames per second
# against the 30 frames/s a camera delivers (the anchor), and what each costs in detections and
# pose error from 2 to 6 m, and the tracker's rate on a filmed sequence (it searches near the
# tag's last corners first). Rendering is not timed.
#
#   bash tools/bench/camera_speed.sh                 # decimation 1, 1.5, 2; 100 frames a range
#   FRAMES=200 BIN=target/debug/swarmsign bash tools/bench/camera_speed.sh 1.5
set -euo pipefail
cd "$(dirname "$0")/../.."
decimations=("$@")
[[ $# -gt 0 ]] || decimations=(1 1.5 2)
frames="${FRAMES:-100}"
bin="${BIN:-target/release/swarmsign}"
[[ -n "${BIN:-}" ]] || cargo build --release --locked -q
out=out/camera_speed
mkdir -p "$out"
for d in "${decimations[@]}"; do
    "$bin" camera measure --frames "$frames" --tag-decimate "$d" --json "$out/measure_d$d.json" > "$out/measure_d$d.txt"
done
python3 - "$out" "${decimations[@]}" <<'PY'
import json, sys
out, decimations = sys.argv[1], sys.argv[2:]
print("| decimation | whole frame: frames/s (1 thread) | vs 30 frames/s | detected at 2 / 4 / 6 m (%) | position err p95 at 6 m (m) | normal err p95 at 6 m (deg) | tracked: frames/s at 2 / 6 m | tracked at 6 m (%) |")
print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
for d in decimations:
    m = json.load(open(f"{out}/measure_d{d}.json"))
    rows = {r["range_m"]: r for r in m["rows"]}
    det = " / ".join(f"{100 * rows[r]['detected'] / rows[r]['frames']:.1f}" if r in rows else "-" for r in (2.0, 4.0, 6.0))
    far = rows.get(6.0) or m["rows"][-1]
    tr = {r["range_m"]: r for r in m["tracking"]}
    fps = " / ".join(f"{tr[r]['frames_per_s']:.0f}" if r in tr else "-" for r in (2.0, 6.0))
    t6 = f"{100 * tr[6.0]['tracked'] / tr[6.0]['frames']:.1f}" if 6.0 in tr else "-"
    print(f"| {d} | {m['frames_per_s']:.0f} | {m['frames_per_s'] / 30:.2f}x | {det} | {far['position_err_m'][1]:.4f} | {far['normal_err_deg'][1]:.2f} | {fps} | {t6} |")
PY

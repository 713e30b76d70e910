#!/usr/bin/env bash
# Frames to poses (issue 28): the AprilTag detectors and the pose solver on rendered 640x480
# frames, one thread, at each decimation of their quad search, side by side in one run: frames
# per second against the 30 frames/s a camera delivers (the anchor), and what each costs in
# detections and pose error from 2 to 6 m, and the tracker's rate on a filmed sequence (it
# searches near the tag's last corners first; kornia-apriltag searches the whole frame).
# Rendering is not timed. Each (detector, decimation) is measured twice, the second time after
# every other has run once, so that a slow spell of the machine shows as a spread.
#
#   bash tools/bench/camera_speed.sh                 # the C library, decimation 1, 1.5, 2; 100 frames a range
#   FRAMES=200 BIN=target/debug/swarmsign bash tools/bench/camera_speed.sh 1.5
#   cargo build --release --features kornia && DETECTORS="apriltag kornia" BIN=target/release/swarmsign \
#       bash tools/bench/camera_speed.sh 1 2     # beside the pure-Rust kornia-apriltag (whole factors only)
set -euo pipefail
cd "$(dirname "$0")/../.."
decimations=("$@")
[[ $# -gt 0 ]] || decimations=(1 1.5 2)
frames="${FRAMES:-100}"
read -r -a detectors <<< "${DETECTORS:-apriltag}"
bin="${BIN:-target/release/swarmsign}"
[[ -n "${BIN:-}" ]] || cargo build --release --locked -q
out=out/camera_speed
mkdir -p "$out"
for pass in 1 2; do
    for det in "${detectors[@]}"; do
        for d in "${decimations[@]}"; do
            "$bin" camera measure --frames "$frames" --detector "$det" --tag-decimate "$d" \
                --json "$out/measure_${det}_d${d}_$pass.json" > "$out/measure_${det}_d${d}_$pass.txt"
        done
    done
done
python3 - "$out" "${detectors[*]}" "${decimations[@]}" <<'PY'
import json, sys
out, detectors, decimations = sys.argv[1], sys.argv[2].split(), sys.argv[3:]
print("| detector | decimation | whole frame: frames/s (1 thread), two passes | vs 30 frames/s | detected at 2 / 4 / 6 m (%) | position err p95 at 6 m (m) | normal err p95 at 6 m (deg) | tracked: frames/s at 2 / 6 m | tracked at 6 m (%) |")
print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
for name in detectors:
    for d in decimations:
        m, again = (json.load(open(f"{out}/measure_{name}_d{d}_{p}.json")) for p in (1, 2))
        rows = {r["range_m"]: r for r in m["rows"]}
        found = " / ".join(f"{100 * rows[r]['detected'] / rows[r]['frames']:.1f}" if r in rows else "-" for r in (2.0, 4.0, 6.0))
        far = rows.get(6.0) or m["rows"][-1]
        tr = {r["range_m"]: r for r in m["tracking"]}
        fps = " / ".join(f"{tr[r]['frames_per_s']:.0f}" if r in tr else "-" for r in (2.0, 6.0))
        t6 = f"{100 * tr[6.0]['tracked'] / tr[6.0]['frames']:.1f}" if 6.0 in tr else "-"
        print(f"| {name} | {d} | {m['frames_per_s']:.0f}, {again['frames_per_s']:.0f} | {m['frames_per_s'] / 30:.2f}x | {found} | "
              f"{far['position_err_m'][1]:.4f} | {far['normal_err_deg'][1]:.2f} | {fps} | {t6} |")
PY

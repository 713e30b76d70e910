#!/usr/bin/env bash
# How short may the codebook's kinemes be (issue 13, item 4)? The 50-message lockstep demo on one
# seed, once per kineme duration T_exec (a copy of configs/codebook.toml with that duration_s), with
# the shipped model: exact readings, spurious ones and the message rate (bits per second, the
# protocol's hovers and transits included). Lockstep: the same numbers on every run, whatever else
# runs on the machine.
#
#   bash tools/bench/codebook_speed.sh                   # T_exec 8, 7.2, 6, 5 s; seed 11; 3 receivers
#   SEED=12 MESSAGES=20 bash tools/bench/codebook_speed.sh 8 6
set -euo pipefail
cd "$(dirname "$0")/../.."
durations=("$@")
[[ $# -gt 0 ]] || durations=(8.0 7.2 6.0 5.0)
seed="${SEED:-11}"
messages="${MESSAGES:-50}"
out=out/codebook_speed
mkdir -p "$out"
cargo build --release --locked -q

for t in "${durations[@]}"; do
    sed -E "s/^duration_s = .*/duration_s = $t/" configs/codebook.toml > "$out/codebook_T$t.toml"
    code=0
    target/release/swarmsign demo --messages "$messages" --receivers 3 --seed "$seed" \
        --codebook "$out/codebook_T$t.toml" --summary "$out/summary_T$t.json" > "$out/demo_T$t.log" 2>&1 || code=$?
    [[ $code == 0 || $code == 2 ]] || { echo "T_exec $t s: the demo failed (exit $code), see $out/demo_T$t.log"; exit 1; }
done

.venv/bin/python - "$out" "${durations[@]}" <<'EOF'
import json, sys
out, durations = sys.argv[1], sys.argv[2:]
print("| T_exec (s) | kineme flown, mean (s) | exact | exact % | spurious per receiver | message period (s) | bit/s |")
print("| ---: | ---: | ---: | ---: | --- | ---: | ---: |")
for t in durations:
    r = json.load(open(f"{out}/summary_T{t}.json"))
    sent = r["sent"]
    flown = sum(s["end_s"] - s["start_s"] for s in sent) / len(sent)
    period = (sent[-1]["end_s"] - sent[0]["end_s"]) / (len(sent) - 1)
    exact = sum(o["correct"] for rx in r["receivers"] for o in rx["outcomes"])
    readings = sum(len(rx["outcomes"]) for rx in r["receivers"])
    spurious = ", ".join(str(rx["spurious"]) for rx in r["receivers"])
    print(f"| {t} | {flown:.2f} | {exact}/{readings} | {100 * exact / readings:.1f} | {spurious} | {period:.2f} | "
          f"{r['bits_per_message'] / period:.3f} |")
EOF

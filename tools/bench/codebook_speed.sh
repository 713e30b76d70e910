#!/usr/bin/env bash
# How fast may messages go (issues 13 and 27)? The 50-message lockstep demo on one seed, once per
# kineme duration T_exec (a copy of configs/codebook.toml with that duration_s) and per entry
# hover (the protocol's `--hover`), with the shipped model: exact readings, spurious ones and the
# message rate (bits per second, the protocol's hovers and transits included). Lockstep: the same
# numbers on every run, whatever else runs on the machine.
#
#   bash tools/bench/codebook_speed.sh                   # T_exec 8, 7.2, 6, 5 s; hover 4 s; seed 11; 3 receivers
#   SEED=12 MESSAGES=20 bash tools/bench/codebook_speed.sh 8 6
#   FLAVOUR=ardupilot HOVERS="4 2 1" bash tools/bench/codebook_speed.sh 8 6
#   SWARMSIGN_BIN=target/debug/swarmsign ...             # a binary already built (default: a release build)
set -euo pipefail
cd "$(dirname "$0")/../.."
durations=("$@")
[[ $# -gt 0 ]] || durations=(8.0 7.2 6.0 5.0)
read -r -a hovers <<< "${HOVERS:-4}"
seed="${SEED:-11}"
messages="${MESSAGES:-50}"
flavour="${FLAVOUR:-px4}"
out=out/codebook_speed
mkdir -p "$out"
bin="${SWARMSIGN_BIN:-}"
if [[ -z "$bin" ]]; then
    cargo build --release --locked -q
    bin=target/release/swarmsign
fi

for t in "${durations[@]}"; do
    sed -E "s/^duration_s = .*/duration_s = $t/" configs/codebook.toml > "$out/codebook_T$t.toml"
    for h in "${hovers[@]}"; do
        code=0
        "$bin" demo --messages "$messages" --receivers 3 --seed "$seed" --flavour "$flavour" --hover "$h" \
            --codebook "$out/codebook_T$t.toml" --summary "$out/summary_T${t}_H$h.json" > "$out/demo_T${t}_H$h.log" 2>&1 || code=$?
        [[ $code == 0 || $code == 2 ]] || { echo "T_exec $t s, hover $h s: the demo failed (exit $code), see $out/demo_T${t}_H$h.log"; exit 1; }
    done
done

python3 - "$out" "$flavour" "${hovers[*]}" "${durations[@]}" <<'EOF'
import json, sys
out, flavour, hovers, durations = sys.argv[1], sys.argv[2], sys.argv[3].split(), sys.argv[4:]
print(f"{flavour} vehicles")
print("| T_exec (s) | hover (s) | kineme flown, mean (s) | exact | exact % | spurious per receiver | message period (s) | bit/s | demo's pass mark |")
print("| ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: | --- |")
for t in durations:
    for h in hovers:
        r = json.load(open(f"{out}/summary_T{t}_H{h}.json"))
        sent = r["sent"]
        flown = sum(s["end_s"] - s["start_s"] for s in sent) / len(sent)
        period = (sent[-1]["end_s"] - sent[0]["end_s"]) / (len(sent) - 1)
        exact = sum(o["correct"] for rx in r["receivers"] for o in rx["outcomes"])
        readings = sum(len(rx["outcomes"]) for rx in r["receivers"])
        spurious = ", ".join(str(rx["spurious"]) for rx in r["receivers"])
        # DemoResult::meets_targets (src/demo.rs): every message flown, every receiver >= 99 %
        # exact with at most one spurious reading per 50 messages
        n = len(sent)
        passed = n == r["planned"] and all(
            100 * sum(o["correct"] for o in rx["outcomes"]) >= 99 * n and rx["spurious"] <= n // 50
            for rx in r["receivers"]
        )
        print(f"| {t} | {h} | {flown:.2f} | {exact}/{readings} | {100 * exact / readings:.1f} | {spurious} | {period:.2f} | "
              f"{r['bits_per_message'] / period:.3f} | {'yes' if passed else 'no'} |")
EOF

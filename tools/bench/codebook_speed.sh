#!/usr/bin/env bash
# How fast may messages go, and how many size levels can a receiver tell apart (issues 13 and
# 27)? The 50-message lockstep demo, once per kineme duration T_exec (a copy of
# configs/codebook.toml with that duration_s), per entry hover (the protocol's `--hover`), per
# hover after the kineme (`--after-hover`), per set of size levels (the copy's levels_m) and per seed, with the shipped model: exact readings,
# spurious ones and the message rate (bits per second, the protocol's hovers and transits
# included). Lockstep: the same numbers on every run, whatever else runs on the machine.
#
#   bash tools/bench/codebook_speed.sh                   # T_exec 8, 7.2, 6, 5 s; hover 4 s; seed 11; 3 receivers
#   SEED=12 MESSAGES=20 bash tools/bench/codebook_speed.sh 8 6
#   FLAVOUR=ardupilot HOVERS="4 2 1" bash tools/bench/codebook_speed.sh 8 6
#   HOVERS=2 AFTERS="1.5 1 0.5" bash tools/bench/codebook_speed.sh 8   # the hover after each kineme
#   SEEDS="11 12 13" LEVELS="shipped 0.6,1.0" bash tools/bench/codebook_speed.sh 8
#   SWARMSIGN_BIN=target/debug/swarmsign ...             # a binary already built (default: a release build)
#   OUT=out/levels_px4 ...                               # where the runs go (default out/codebook_speed)
#
# LEVELS: space-separated level sets, each comma-separated metres, or `shipped` (the default):
# the codebook's own. With several seeds, a last row per setting sums them. Each seed and level
# set draws its own messages, so compare sums over several seeds, not single runs.
set -euo pipefail
cd "$(dirname "$0")/../.."
durations=("$@")
[[ $# -gt 0 ]] || durations=(8.0 7.2 6.0 5.0)
read -r -a hovers <<< "${HOVERS:-4}"
read -r -a afters <<< "${AFTERS:-1.5}"
read -r -a seeds <<< "${SEEDS:-${SEED:-11}}"
read -r -a level_sets <<< "${LEVELS:-shipped}"
messages="${MESSAGES:-50}"
flavour="${FLAVOUR:-px4}"
out="${OUT:-out/codebook_speed}"
mkdir -p "$out"
bin="${SWARMSIGN_BIN:-}"
if [[ -z "$bin" ]]; then
    cargo build --release --locked -q
    bin=target/release/swarmsign
fi

for t in "${durations[@]}"; do
    for l in "${level_sets[@]}"; do
        cb="$out/codebook_T${t}_L$l.toml"
        sed -E "s/^duration_s = .*/duration_s = $t/" configs/codebook.toml > "$cb"
        [[ $l == shipped ]] || sed -i -E "s/^levels_m = .*/levels_m = [${l//,/, }]/" "$cb"
        for h in "${hovers[@]}"; do
            for a in "${afters[@]}"; do
                for seed in "${seeds[@]}"; do
                    run="T${t}_H${h}_A${a}_L${l}_S$seed"
                    code=0
                    "$bin" demo --messages "$messages" --receivers 3 --seed "$seed" --flavour "$flavour" --hover "$h" \
                        --after-hover "$a" --codebook "$cb" --summary "$out/summary_$run.json" > "$out/demo_$run.log" 2>&1 || code=$?
                    [[ $code == 0 || $code == 2 ]] || { echo "$run: the demo failed (exit $code), see $out/demo_$run.log"; exit 1; }
                done
            done
        done
    done
done

python3 - "$out" "$flavour" "${hovers[*]}" "${afters[*]}" "${level_sets[*]}" "${seeds[*]}" "${durations[@]}" <<'EOF'
import json, sys
out, flavour = sys.argv[1], sys.argv[2]
hovers, afters, level_sets, seeds = sys.argv[3].split(), sys.argv[4].split(), sys.argv[5].split(), sys.argv[6].split()
durations = sys.argv[7:]
print(f"{flavour} vehicles")
print("| T_exec (s) | hover (s) | after (s) | levels (m) | seed | kineme flown, mean (s) | exact | exact % | spurious per receiver | message period (s) | bit/s | demo's pass mark |")
print("| ---: | ---: | ---: | --- | ---: | ---: | ---: | ---: | --- | ---: | ---: | --- |")
for t in durations:
    for l in level_sets:
        for h in hovers:
            for a in afters:
                total_exact = total_readings = total_spurious = 0
                for seed in seeds:
                    r = json.load(open(f"{out}/summary_T{t}_H{h}_A{a}_L{l}_S{seed}.json"))
                    sent = r["sent"]
                    flown = sum(s["end_s"] - s["start_s"] for s in sent) / len(sent)
                    period = (sent[-1]["end_s"] - sent[0]["end_s"]) / (len(sent) - 1)
                    exact = sum(o["correct"] for rx in r["receivers"] for o in rx["outcomes"])
                    readings = sum(len(rx["outcomes"]) for rx in r["receivers"])
                    total_exact += exact
                    total_readings += readings
                    total_spurious += sum(rx["spurious"] for rx in r["receivers"])
                    spurious = ", ".join(str(rx["spurious"]) for rx in r["receivers"])
                    # DemoResult::meets_targets (src/demo.rs): every message flown, every receiver >= 99 %
                    # exact with at most one spurious reading per 50 messages
                    n = len(sent)
                    passed = n == r["planned"] and all(
                        100 * sum(o["correct"] for o in rx["outcomes"]) >= 99 * n and rx["spurious"] <= n // 50
                        for rx in r["receivers"]
                    )
                    print(f"| {t} | {h} | {a} | {l} | {seed} | {flown:.2f} | {exact}/{readings} | {100 * exact / readings:.1f} | "
                          f"{spurious} | {period:.2f} | {r['bits_per_message'] / period:.3f} | {'yes' if passed else 'no'} |")
                if len(seeds) > 1:
                    print(f"| {t} | {h} | {a} | {l} | all | | {total_exact}/{total_readings} | "
                          f"{100 * total_exact / total_readings:.1f} | {total_spurious} in all | | | |")
EOF

#!/usr/bin/env bash
# The flight and sim tests with every core busy: starts one CPU-burning process per core, runs the
# MAVLink, sim and flight test targets RUNS times in a row (default 10), and stops at the first
# failure. Proves that the timing-sensitive tests survive a loaded machine (a cargo build beside
# them, a training run).
#
#   bash tools/stress/flight_tests_busy.sh [RUNS]
set -euo pipefail
cd "$(dirname "$0")/../.."
runs="${1:-10}"
targets=(--test flight --test sim_flight --test sim_faults --test mav_commands --test mav_link --test mav_params)
cargo test --locked --no-run "${targets[@]}" >/dev/null 2>&1 || cargo test --locked --no-run "${targets[@]}"

burners=()
stop_burners() { for p in "${burners[@]}"; do kill "$p" 2>/dev/null || true; done; }
trap stop_burners EXIT
for _ in $(seq "$(nproc)"); do
  ( while :; do :; done ) &
  burners+=("$!")
done
echo "busy: ${#burners[@]} burner processes on $(nproc) cores"

export RUST_TEST_THREADS="${RUST_TEST_THREADS:-2}"
for i in $(seq "$runs"); do
  start=$(date +%s)
  if ! cargo test --locked -q "${targets[@]}" >"target/stress_run_$i.log" 2>&1; then
    echo "run $i of $runs FAILED after $(( $(date +%s) - start )) s: target/stress_run_$i.log"
    grep -E "panicked|FAILED|failed" "target/stress_run_$i.log" | head -20
    exit 1
  fi
  passed=$(grep -Eo "[0-9]+ passed" "target/stress_run_$i.log" | awk '{s+=$1} END {print s}')
  echo "run $i of $runs: ok ($passed tests passed, $(( $(date +%s) - start )) s)"
done
echo "$runs of $runs runs passed with every core busy"

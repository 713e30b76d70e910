#!/usr/bin/env bash
# A seeded demo, RUNS times (default 5), and whether every run wrote the same summary.json. With
# BUSY=1 one CPU-burning process per core runs beside it, so the runs are scheduled differently.
# Extra arguments go to `swarmsign demo` (e.g. --messages 10 --receivers 3 --realtime).
#
#   bash tools/stress/demo_repeat.sh [RUNS] [demo arguments...]
#   BUSY=1 bash tools/stress/demo_repeat.sh 5 --seed 1
set -euo pipefail
cd "$(dirname "$0")/../.."
runs="${1:-5}"
shift || true
cargo build --release --locked -q
out=out/demo_repeat
rm -rf "$out"
mkdir -p "$out"

burners=()
stop_burners() { for p in "${burners[@]}"; do kill "$p" 2>/dev/null || true; done; }
trap stop_burners EXIT
if [ "${BUSY:-0}" = 1 ]; then
  for _ in $(seq "$(nproc)"); do
    ( while :; do :; done ) &
    burners+=("$!")
  done
  echo "busy: ${#burners[@]} burner processes on $(nproc) cores"
fi

for i in $(seq "$runs"); do
  start=$(date +%s)
  code=0
  target/release/swarmsign demo "$@" --summary "$out/summary_$i.json" >"$out/run_$i.log" 2>&1 || code=$?
  echo "run $i: exit $code, $(( $(date +%s) - start )) s, $(grep -E '^lockstep|^real time' "$out/run_$i.log" || true)"
done
sha256sum "$out"/summary_*.json
if [ "$(sha256sum "$out"/summary_*.json | awk '{print $1}' | sort -u | wc -l)" = 1 ]; then
  echo "all $runs summaries identical"
else
  echo "summaries differ: diff $out/summary_1.json $out/summary_2.json"
  exit 1
fi

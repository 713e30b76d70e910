#!/usr/bin/env bash
# Ships the decoder campaign's best checkpoint (issue 13) and writes its card:
#   export the best best.pt over the campaign's phases (campaign.py --best-ckpt) -> models/trajdecoder.onnx (+ .json) -> evaluate it on the
#   three test sets (configs/dataset/{test,domain_test,live_test}.toml, generated where missing) ->
#   the duration sweep (`swarmsign eval`) -> the held-out recipe (tools/train/heldout.py) -> the
#   50-message demo on 3 receivers (2, 4, 6 m) ->
#   models/trajdecoder.md. Every figure of the card is read from the files this writes under
#   tools/train/campaign/shipped/ (committed with the model), nothing is typed in.
#
#   bash tools/train/ship_campaign.sh              # about 10 min on the 2-core box
#   DEMO_SEED=12 bash tools/train/ship_campaign.sh  # another demo seed (default 11)
#   SKIP_BUILD=1 bash tools/train/ship_campaign.sh  # the release binary is current
#   SKIP_BUILD=1 BIN=target/debug/swarmsign bash tools/train/ship_campaign.sh  # no release build (a fresh machine)
#   CKPT=tools/train/campaign/run/best.pt bash tools/train/ship_campaign.sh  # that phase's best, not the campaign's
#   CARD_ONLY=1 CKPT=... bash tools/train/ship_campaign.sh  # rewrite the card from the files in shipped/, measure nothing
#
# It ships whatever best.pt holds: run it when the campaign's best validation score beats the
# shipped model's (models/trajdecoder.json, state.best_score), then read the card's targets table
# before committing. Keep it only if it beats the shipped model on the test set without losing a
# target the shipped model meets; otherwise `git checkout -- models tools/train/campaign/shipped`,
# write why in tools/train/campaign/ship_check_sessionN.md (the card links it), and rewrite the
# card for the shipped phase (CKPT=tools/train/campaign/PHASE/best.pt). Then run the tests.
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$ROOT"
PY="$ROOT/.venv/bin/python"
BIN="${BIN:-$ROOT/target/release/swarmsign}"  # BIN=target/debug/swarmsign with SKIP_BUILD=1: no release build
MODEL=models/trajdecoder.onnx
SHIPPED=tools/train/campaign/shipped
DEMO_SEED="${DEMO_SEED:-11}"
# the paper's test set, the operating domain, the live protocol, and the live protocol read through
# the camera's tag estimator (issue 28) and flown by the firmware's vehicle models (issue 27)
TEST_SETS="test domain_test live_test live_camera_test live_flown_test"
mkdir -p "$SHIPPED"

BEST="${CKPT:+$ROOT/$CKPT}"
BEST="${BEST:-$(cd tools/train && "$PY" campaign.py --best-ckpt)}"
[[ -f "$BEST" ]] || { echo "no checkpoint at $BEST"; exit 1; }
RUN="$(dirname "$BEST")"
DEMO_COMMAND="swarmsign demo --messages 50 --receivers 3 --seed $DEMO_SEED"

if [[ "${CARD_ONLY:-0}" != 1 ]]; then
    [[ "${SKIP_BUILD:-0}" == 1 ]] || cargo build --release --locked
    ORT="$(ls "$ROOT"/.venv/lib/python3*/site-packages/onnxruntime/capi/libonnxruntime.so* | head -n 1)"

    echo "== test sets"
    for name in $TEST_SETS; do
        if [[ -f "data/$name/manifest.json" ]]; then
            echo "data/$name: present"
        else
            "$BIN" dataset --config "configs/dataset/$name.toml" --out "data/$name"
        fi
    done

    echo "== export"
    (cd tools/train && "$PY" export.py --ckpt "$BEST" --out "$ROOT/$MODEL")

    echo "== evaluate"
    for name in $TEST_SETS; do
        (cd tools/train && "$PY" evaluate.py --model "$ROOT/$MODEL" --data "$ROOT/data/$name" \
            --json "$ROOT/$SHIPPED/eval_$name.json")
    done
    "$BIN" eval --model "$MODEL" --data data/test --out "$SHIPPED/swarmsign_eval" --onnxruntime "$ORT"

    echo "== held-out recipe (the paper's degree-8 kinemes, and our own plans)"
    "$PY" tools/train/heldout.py --swarmsign "$BIN" --model "$MODEL" --durations 4,5,6,8 \
        --recipe paper --recipe ours --json "$SHIPPED/heldout.json"

    echo "== demo (seed $DEMO_SEED)"
    # exit 2 = the demo missed its pass mark (DemoResult::meets_targets): a measurement, not a failure here
    $BIN demo --messages 50 --receivers 3 --seed "$DEMO_SEED" --model "$MODEL" \
        --summary "$SHIPPED/demo_seed$DEMO_SEED.json" || [[ $? == 2 ]]
fi

echo "== card"
cd tools/train
"$PY" model_card.py --eval "$ROOT/$SHIPPED/eval_test.json" --run "$RUN" --onnx "$ROOT/$MODEL" \
    --train-config configs/dataset/train.toml --test-config configs/dataset/test.toml \
    --run-label "the campaign" --campaign campaign \
    --extra-eval "Operating-domain test set (configs/dataset/domain_test.toml: size ≥ 0.4 m, T_exec 7.2–11 s, completeness ≥ 0.6)=$ROOT/$SHIPPED/eval_domain_test.json" \
    --extra-eval "Live test set (configs/dataset/live_test.toml: the operating domain between hovers of 0.5–4.5 s, 40 % of windows ending 0.1–1.5 s after the kineme)=$ROOT/$SHIPPED/eval_live_test.json" \
    --extra-eval "Camera test set (configs/dataset/live_camera_test.toml: the first 1,000 of the live test set with the noise of the tag pose estimator, measured by swarmsign camera measure, docs/camera/)=$ROOT/$SHIPPED/eval_live_camera_test.json" \
    --extra-eval "Flown test set (configs/dataset/live_flown_test.toml: the first 1,000 of the live test set flown by the PX4 and ArduPilot vehicle models, src/dataset/flown.rs)=$ROOT/$SHIPPED/eval_live_flown_test.json" \
    --demo-summary "$ROOT/$SHIPPED/demo_seed$DEMO_SEED.json" --demo-command "$DEMO_COMMAND" \
    --sweep "$ROOT/$SHIPPED/swarmsign_eval/report.json" --heldout "$ROOT/$SHIPPED/heldout.json" \
    --command "cd tools/train && ../../.venv/bin/python campaign.py --minutes 90   # each session, until the schedule's last epoch; then: bash tools/train/ship_campaign.sh" \
    --out "$ROOT/${MODEL%.onnx}.md"
echo "== done: $MODEL, ${MODEL%.onnx}.md, $SHIPPED/"

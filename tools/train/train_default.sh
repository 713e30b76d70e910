#!/usr/bin/env bash
# The whole default-model pipeline, from the committed code and configs:
#   build the release binary -> generate the train/validation shards (configs/dataset/train.toml)
#   and the test set (configs/dataset/test.toml) -> train (stage 1) -> generate the operating-domain
#   shards (configs/dataset/domain.toml, domain_test.toml) -> fine-tune on them (stage 2,
#   FINETUNE) -> generate the live shards (configs/dataset/live.toml, live_test.toml: long hovers,
#   windows ending just after the kineme) -> fine-tune on them (stage 3, LIVE) -> export
#   models/trajdecoder.onnx -> evaluate on the three test sets -> write the model card
#   models/trajdecoder.md.
#
#   bash tools/train/train_default.sh                               # default: config/default_cpu.py
#                                                                   #   then config/domain_finetune.py
#                                                                   #   then config/live_finetune.py
#   CONFIG=config/full_gpu.py FINETUNE= LIVE= bash tools/train/train_default.sh   # paper size, one stage
#
# CONFIG is relative to tools/train. Shards that already exist are not generated again, and a
# finished training is not repeated unless FORCE_TRAIN=1 (a stopped one: RESUME=1 goes on from its
# last checkpoint). MODEL (default models/trajdecoder.onnx) names the exported file; the card goes
# next to it with the .md suffix. For checking the pipeline itself without building or generating:
#   SKIP_BUILD=1 SKIP_DATA=1 TEST_DATA=target/test-shards/tiny CONFIG=config/smoke.py FINETUNE= LIVE= \
#   MODEL=out/smoke/trajdecoder.onnx bash tools/train/train_default.sh
set -euo pipefail
ROOT="$(cd "$(dirname "$0")/../.." && pwd)"
cd "$ROOT"
CONFIG="${CONFIG:-config/default_cpu.py}"
FINETUNE="${FINETUNE-config/domain_finetune.py}"   # empty: no stage 2
LIVE="${LIVE-config/live_finetune.py}"             # empty: no stage 3
MODEL="${MODEL:-models/trajdecoder.onnx}"
PY="$ROOT/.venv/bin/python"
TRAIN_TOML=configs/dataset/train.toml
TEST_TOML=configs/dataset/test.toml
TEST_DATA="${TEST_DATA:-data/test}"
DOMAIN_TOML=configs/dataset/domain.toml
DOMAIN_TEST_TOML=configs/dataset/domain_test.toml
DOMAIN_TEST_DATA="${DOMAIN_TEST_DATA:-data/domain_test}"
LIVE_TOML=configs/dataset/live.toml
LIVE_TEST_TOML=configs/dataset/live_test.toml
LIVE_TEST_DATA="${LIVE_TEST_DATA:-data/live_test}"

echo "== environment"
bash tools/setup.sh

BIN="${BIN:-$ROOT/target/release/swarmsign}"
if [[ "${SKIP_BUILD:-0}" != 1 ]]; then
    echo "== release binary"
    cargo build --release --locked
fi

# Reads a key of a training config (config file over train.py's DEFAULTS), paths made absolute:
# config_value KEY [CONFIG_FILE, default $CONFIG].
config_value() {
    (cd tools/train && "$PY" -c "
import sys, os; sys.argv = ['x']
from train import DEFAULTS; from configurator import configure
c = dict(DEFAULTS); configure(c, ['${2:-$CONFIG}'])
v = c['$1']
print(os.path.abspath(v) if ('$1'.endswith('_dir') or '$1' == 'init_ckpt') and v else v)")
}
TRAIN_DIR="$(config_value train_dir)"
VAL_DIR="$(config_value val_dir)"
OUT_DIR="$(config_value out_dir)"
SHARDS="$(config_value train_shards),$(config_value val_shards)"

# generate DIR TOML [shard indices, comma separated; empty = all]
generate() {
    local dir="$1" toml="$2" wanted="$3"
    local count
    count="$("$PY" -c "import tomllib, math; d = tomllib.load(open('$toml', 'rb'))['dataset']; print(math.ceil(d['samples'] / d['shard_size']))")"
    if [[ -z "${wanted//,/}" ]] || ! "$BIN" dataset --help | grep -q -- "--shard"; then
        wanted="$(seq -s, 0 $((count - 1)))"
        local missing=0
        for j in ${wanted//,/ }; do [[ -f "$dir/$(printf 'shard-%05d-of-%05d.safetensors' "$j" "$count")" ]] || missing=1; done
        if [[ $missing == 1 ]]; then "$BIN" dataset --config "$toml" --out "$dir"; else echo "$dir: complete"; fi
        return
    fi
    for j in $(echo "${wanted//,/ }" | tr ' ' '\n' | sort -nu); do
        local file="$dir/$(printf 'shard-%05d-of-%05d.safetensors' "$j" "$count")"
        if [[ -f "$file" ]]; then echo "$file: present"; continue; fi
        "$BIN" dataset --config "$toml" --out "$dir" --shard "$j/$count"
    done
}

echo "== data"
if [[ "${SKIP_DATA:-0}" == 1 ]]; then
    echo "SKIP_DATA=1: using the folders as they are"
elif [[ -n "$VAL_DIR" && "$VAL_DIR" != "$TRAIN_DIR" ]]; then
    generate "$TRAIN_DIR" "$TRAIN_TOML" "$(config_value train_shards)"
    generate "$VAL_DIR" "$TRAIN_TOML" "$(config_value val_shards)"
else
    generate "$TRAIN_DIR" "$TRAIN_TOML" "$SHARDS"
fi
[[ "${SKIP_DATA:-0}" == 1 ]] || generate "$TEST_DATA" "$TEST_TOML" ""

echo "== train ($CONFIG -> $OUT_DIR)"
cd tools/train
if [[ "${RESUME:-0}" == 1 ]]; then
    "$PY" train.py "$CONFIG" --init_from=resume
elif [[ "${FORCE_TRAIN:-0}" == 1 || ! -f "$OUT_DIR/train_info.json" ]]; then
    rm -f "$OUT_DIR/metrics.csv"
    "$PY" train.py "$CONFIG"
else
    echo "$OUT_DIR/train_info.json exists: training done (FORCE_TRAIN=1 repeats it)"
fi

BEST="$OUT_DIR/best.pt"
RUN_DIR="$OUT_DIR"
CARD_EXTRA=()
RUN_LABEL="the paper's train distribution"
# finetune STAGE_CONFIG DATA_TOML TEST_TOML TEST_DIR LABEL: fine-tune $BEST on DATA_TOML's shards;
# the stage before becomes a --stage of the card, and this one its --run.
finetune() {
    local stage="$1" toml="$2" test_toml="$3" test_dir="$4" label="$5"
    cd "$ROOT"
    local dir
    dir="$(config_value out_dir "$stage")"
    echo "== data for $stage"
    if [[ "${SKIP_DATA:-0}" != 1 ]]; then
        generate "$(config_value train_dir "$stage")" "$toml" \
            "$(config_value train_shards "$stage"),$(config_value val_shards "$stage")"
        generate "$test_dir" "$test_toml" ""
    fi
    echo "== fine-tune ($stage -> $dir)"
    cd tools/train
    if [[ "${FORCE_TRAIN:-0}" == 1 || ! -f "$dir/train_info.json" ]]; then
        rm -f "$dir/metrics.csv"
        "$PY" train.py "$stage" --init_ckpt="$BEST"
    else
        echo "$dir/train_info.json exists: fine-tuning done (FORCE_TRAIN=1 repeats it)"
    fi
    CARD_EXTRA+=(--stage "$RUN_LABEL=$RUN_DIR")
    RUN_LABEL="$label"
    BEST="$dir/best.pt"
    RUN_DIR="$dir"
}
EVALS=()   # TITLE=DATA_DIR=JSON_NAME of the extra test sets
if [[ -n "$FINETUNE" ]]; then
    finetune "$FINETUNE" "$DOMAIN_TOML" "$DOMAIN_TEST_TOML" "$DOMAIN_TEST_DATA" \
        "fine-tuned on the operating domain ($DOMAIN_TOML)"
    EVALS+=("Operating-domain test set ($DOMAIN_TEST_TOML: size ≥ 0.4 m, T_exec 7.2–11 s, completeness ≥ 0.6)=$DOMAIN_TEST_DATA=eval_domain_test")
fi
if [[ -n "$LIVE" ]]; then
    finetune "$LIVE" "$LIVE_TOML" "$LIVE_TEST_TOML" "$LIVE_TEST_DATA" \
        "fine-tuned on the live receiver's windows ($LIVE_TOML)"
    EVALS+=("Live test set ($LIVE_TEST_TOML: the operating domain between hovers of 0.5–4.5 s, 40 % of windows ending 0.1–1.5 s after the kineme)=$LIVE_TEST_DATA=eval_live_test")
fi
cd "$ROOT/tools/train"

echo "== export, evaluate, model card"
"$PY" export.py --ckpt "$BEST" --out "$ROOT/$MODEL"
"$PY" evaluate.py --model "$ROOT/$MODEL" --data "$ROOT/$TEST_DATA" --json "$RUN_DIR/eval_test.json" --md "$RUN_DIR/eval_test.md"
for e in "${EVALS[@]}"; do
    IFS== read -r title data name <<< "$e"
    "$PY" evaluate.py --model "$ROOT/$MODEL" --data "$ROOT/$data" --json "$RUN_DIR/$name.json" --md "$RUN_DIR/$name.md"
    CARD_EXTRA+=(--extra-eval "$title=$RUN_DIR/$name.json")
done
# The short runs of experiments.sh, where they have been run.
for e in "embedding as is, train distribution, 3 x 10k=ab_scale_False" \
         "embedding x sqrt(d_model), train distribution, 3 x 10k=ab_scale_True" \
         "operating domain from scratch, 3 x 10k=ab_domain" \
         "operating domain from scratch, lr 3e-3, 1 x 10k=ab_domain_lr3" \
         "stage 1 fine-tuned on the operating domain, 1 x 10k=ab_finetune"; do
    if [[ -f "$ROOT/out/${e#*=}/metrics.csv" ]]; then
        CARD_EXTRA+=(--experiment "${e%%=*}=$ROOT/out/${e#*=}")
    fi
done
# The live measurement, where it has been run with this model (it takes about 15 minutes):
DEMO_COMMAND="swarmsign demo --messages 50 --ranges 2,3,4,5,6,8 --seed 8 --summary out/demo/validation50.json"
if [[ -f "$ROOT/out/demo/validation50.json" ]]; then
    CARD_EXTRA+=(--demo-summary "$ROOT/out/demo/validation50.json" --demo-command "$DEMO_COMMAND")
fi
"$PY" model_card.py --eval "$RUN_DIR/eval_test.json" --run "$RUN_DIR" --run-label "$RUN_LABEL" --onnx "$ROOT/$MODEL" \
    --train-config "$TRAIN_TOML" --test-config "$TEST_TOML" "${CARD_EXTRA[@]}" \
    --command "$( [[ "$CONFIG" == config/default_cpu.py ]] && echo "bash tools/train/train_default.sh" || echo "CONFIG=$CONFIG bash tools/train/train_default.sh")" \
    --out "$ROOT/${MODEL%.onnx}.md"
echo "== done: $MODEL, ${MODEL%.onnx}.md"

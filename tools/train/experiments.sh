#!/usr/bin/env bash
# The short runs the model card lists under "Experiments behind the choices", each one training
# process on one thread (they ran beside the main training on this 2-core machine). Needs the
# shards of train_default.sh (data/train, data/domain) and, for the fine-tuning run, stage 1
# (out/default_cpu/best.pt).
#   bash tools/train/experiments.sh
set -euo pipefail
cd "$(dirname "$0")"
PY=../../.venv/bin/python
COMMON=(config/default_cpu.py --max_minutes=0 --num_threads=1 --progress=False)
TRAIN10K=(--train_shards=0 --train_samples=10000 --val_samples=2000)
DOMAIN10K=(--train_dir=../../data/domain --train_shards=0 --val_dir=../../data/domain --val_shards=1 --val_samples=2000)
# 1. does scaling the patch embedding by sqrt(d_model) speed up early learning? (train distribution)
for s in False True; do
    "$PY" train.py "${COMMON[@]}" "${TRAIN10K[@]}" --max_epochs=3 --scale_embed=$s --out_dir=../../out/ab_scale_$s
done
# 2. is the operating domain alone learnable faster from scratch? (3 epochs of 10k; lr 1e-3, then 3e-3 for 1)
"$PY" train.py "${COMMON[@]}" "${DOMAIN10K[@]}" --max_epochs=3 --out_dir=../../out/ab_domain
"$PY" train.py "${COMMON[@]}" "${DOMAIN10K[@]}" --max_epochs=1 --learning_rate=3e-3 --out_dir=../../out/ab_domain_lr3
# 3. one epoch of fine-tuning stage 1 on the same 10k domain samples
"$PY" train.py "${COMMON[@]}" "${DOMAIN10K[@]}" --max_epochs=1 --init_from=finetune \
    --init_ckpt=../../out/default_cpu/best.pt --out_dir=../../out/ab_finetune

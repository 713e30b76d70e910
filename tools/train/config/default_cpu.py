# The shipped default model (models/trajdecoder.onnx), sized for this 2-core CPU.
# Stage 1 of 2 (stage 2: config/domain_finetune.py). Why this size: NOTES.md measures d_model 64 /
# 3 layers at ~200 samples/s training here (d_model 128 / 4 layers: ~70), so 30k samples take
# ~2.5 min an epoch with one thread; 25 epochs took 75 min (model card).
# The paper's architecture is kept whole (all three inputs, k = 4, [CLS], four heads); only width,
# depth and the data volume shrink. config/full_gpu.py is the paper-size run.
train_dir = "../../data/train"      # configs/dataset/train.toml (seed 20250101), 10 shards of 10k
train_shards = "0,4,8"              # 30k samples; any shards are i.i.d. draws of the same config
val_dir = "../../data/train"
val_shards = "9"                    # a shard never trained on: the early-stopping split
val_samples = 5000                  # 5k keep validation under ~10 s an epoch on the CPU
out_dir = "../../out/default_cpu"
d_model = 64
n_head = 4
n_layer = 3
d_ff = 256
d_head = 64
dropout = 0.1
batch_size = 128                    # the batch NOTES.md timed
learning_rate = 1e-3                # Adam; ReduceLROnPlateau halves it after 2 flat epochs
max_epochs = 25                     # the validation score still rose ~0.002 an epoch at the end
max_minutes = 0.0                   # no cap: the epochs decide
early_stop_patience = 4

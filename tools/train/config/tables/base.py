# The shared recipe of every row of the paper's tables (tables.py): each row's config goes over this
# file, then the budget (max_minutes, no epoch cap, no early stop) and out_dir. Only keys that both
# train.py and train_images.py take, so one base serves the decoders and the image baselines; the
# decoder size is train.py's default (d_model 64, 3 layers: the shipped model's). Paths are relative
# to tools/train, where the scripts run.
train_dir = "../../data/train"      # configs/dataset/train.toml (seed 20250101), 10 shards of 10k
train_shards = "0,4,8"              # 30k samples, as config/default_cpu.py
val_dir = "../../data/train"
val_shards = "9"                    # a shard never trained on
val_samples = 5000                  # validation under ~10 s an epoch on the 2-core CPU
batch_size = 128
learning_rate = 1e-3                # Adam, ReduceLROnPlateau on the validation score: the paper's recipe
amp_cpu = True                      # bf16 autocast where the CPU has AMX/AVX512-BF16: 1.33x samples/s (recipe study, bf16_cpu)

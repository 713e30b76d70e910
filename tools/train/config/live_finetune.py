# Stage 3 of the shipped default model: fine-tune stage 2 (config/domain_finetune.py) on the operating
# domain as a live receiver sees it (configs/dataset/live.toml: hovers of 0.5-4.5 s between kinemes,
# 40 % of kineme windows ending 0.1-1.5 s after the kineme). Stage 2 read those windows worst: on
# live_test, class 0 (long hovers) 50.6 % right, windows ending < 0.5 s after the kineme 82.6 %;
# in a recorded demo, windows ending < 1 s after the kineme 47 % (tools/train/demo_eval.py).
train_dir = "../../data/live"       # configs/dataset/live.toml (seed 20261213), 3 shards of 10k
train_shards = "0,1"
val_dir = "../../data/live"
val_shards = "2"
val_samples = 3000
out_dir = "../../out/live_finetune"
init_from = "finetune"
init_ckpt = "../../out/domain_finetune/best.pt"
batch_size = 128
learning_rate = 1e-3
max_epochs = 10
max_minutes = 0.0                   # no cap: the epochs decide
early_stop_patience = 3

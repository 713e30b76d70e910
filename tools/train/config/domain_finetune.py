# Stage 2 of the shipped default model: fine-tune stage 1 (config/default_cpu.py, the paper's
# train distribution) on the operating domain (configs/dataset/domain.toml: size >= 0.4 m, 7.2-11 s,
# completeness >= 0.6), where the demo and real flights decode. Measured (model card): from
# scratch this data reaches F1 classif 14.5 % on its validation split after 3 epochs of 10k; one
# epoch of fine-tuning from stage 1 reaches 60.7 %.
train_dir = "../../data/domain"     # configs/dataset/domain.toml (seed 20250303), 4 shards of 10k
train_shards = "0,2,3"
val_dir = "../../data/domain"
val_shards = "1"
val_samples = 3000
out_dir = "../../out/domain_finetune"
init_from = "finetune"
init_ckpt = "../../out/default_cpu/best.pt"
batch_size = 128
learning_rate = 1e-3
max_epochs = 22                     # still improving slowly (+0.7 % F1 over epochs 19-22); the session stopped here
max_minutes = 0.0                   # no cap: the epochs decide
early_stop_patience = 4

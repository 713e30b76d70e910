# Paper-size run for a GPU (CUDA, bf16 autocast): the whole 100k train.toml set less the
# validation shard, a wider and deeper encoder, and enough epochs for ReduceLROnPlateau and the
# early stop to decide when to end. The paper does not state its width or depth: d_model 128,
# 4 layers, 8 heads is our reading of a "small ViT-like" decoder; change it here, not in code.
train_dir = "../../data/train"      # configs/dataset/train.toml (seed 20250101), 10 shards of 10k
train_shards = "0,1,2,3,4,5,6,7,8"  # 90k samples
val_dir = "../../data/train"
val_shards = "9"                    # 10k held out for early stopping
out_dir = "../../out/full_gpu"
d_model = 128
n_head = 8
n_layer = 4
d_ff = 512
d_head = 128
dropout = 0.1
batch_size = 256                    # plenty of GPU memory; more steps per second than 128
learning_rate = 5e-4
max_epochs = 200                    # the early stop ends it first
lr_patience = 4
early_stop_patience = 12
eval_batch_size = 2048

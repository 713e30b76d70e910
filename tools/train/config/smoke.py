# Seconds-long end-to-end run: proves that loading, training, validation, checkpoints and the CSV
# log work, not that the model learns. Point train_dir at any small set (the tests write a synthetic
# one; target/test-shards/tiny is the real 300-sample set that `cargo test --test dataset` writes).
train_dir = "../../target/test-shards/tiny"
out_dir = "../../out/smoke"
val_fraction = 0.2      # no separate validation folder: hold out the last 20 %
d_model = 16            # tiny everything: the point is speed
n_head = 2
n_layer = 1
d_ff = 32
d_head = 16
batch_size = 32
max_epochs = 2
progress = False        # keeps test logs readable

# The decoder campaign (issue 13): one long run, continued session after session by campaign.py,
# its checkpoint, optimiser, schedule and data cursor committed in tools/train/campaign/run/.
# The recipe is what the fixed-budget study (campaign/recipe_study_10min/) kept; see its README.
#
# Data: a fresh mix every epoch (online.py), 70 % the paper's train distribution (train.toml) and
# 30 % the same kinemes as a live receiver sees them (live_wide.toml: flight-script transits,
# take-offs, long hovers, windows ending just after the kineme), so that one set of weights
# serves the paper's test and the demo. Validation stays the paper's: train.toml shard 9.
# Paths are relative to tools/train, where train.py runs.
val_dir = "../../data/train"
val_shards = "9"
val_samples = 5000
online_config = "../../configs/dataset/train.toml,../../configs/dataset/live_wide.toml"
online_shares = (0.7, 0.3)
online_samples = 30000
out_dir = "campaign/run"
# Model: the shipped architecture (d_model 64, 3 pre-LN layers), so that the first session starts
# from the shipped weights instead of from nothing (campaign.py imports them).
d_model = 64
n_head = 4
n_layer = 3
d_ff = 256
d_head = 64
dropout = 0.1
norm_first = True
# Optimisation: AdamW, a short warm-up, then one cosine over the whole campaign's planned epochs
# (280 epochs of 30k: about 4 sessions of 90 min at ~420 samples/s); session_minutes, not
# max_minutes, ends each session, so the cosine keeps its end across resumes.
optimizer = "adamw"
weight_decay = 0.05
schedule = "cosine"
learning_rate = 1e-3                # peak: lower than the study's 2e-3, the weights are trained already
warmup_steps = 200
min_lr = 1e-5
grad_clip = 1.0
label_smoothing = 0.1
batch_size = 128
max_epochs = 280
max_minutes = 0.0
early_stop_patience = 1_000_000     # the plan ends the run, not a plateau: campaign.py watches the score
amp_cpu = True                      # bf16 autocast where the CPU has AMX/AVX512-BF16: 1.33x samples/s in the study
progress = False

# The campaign's third phase (issue 27, item 1), applied over config/campaign.py and
# config/campaign_l6.py (the 6-layer model, validation on the paper's train.toml shard 9, the
# recipe). It fine-tunes run_l6's best.pt on data that includes kinemes as firmware flies them:
# the shipped model read 7 points less class F1 on flown kinemes (live_flown_test.toml) than on
# the same kinemes as planned (campaign/flown_baseline_session15.md), and 44-89 % exact on the
# SITL read-back of readback.toml (docs/sitl/).
# Data: 60 % train.toml (the paper's protocol, so its tables hold), 40 % live_wide_flown.toml
# (live_wide.toml with 60 % of the streams flown by the PX4 / ArduPilot vehicle models): 24 % of
# every epoch flown, 16 % live as planned.
out_dir = "campaign/run_flown"
online_config = "../../configs/dataset/train.toml,../../configs/dataset/live_wide_flown.toml"
online_shares = (0.6, 0.4)
online_seed_base = 3_000_000        # run_l6 drew from 2,000,000 on (64 seeds)
learning_rate = 2e-4                # a fine-tune of trained weights to a shifted mix: below run_l6's 3e-4
grow_layers = 0                     # run_l6 grew to 6 layers already: none to add
# One cosine of 24 epochs: ~5 min an epoch on the 2-core AMD box (fp32, ~110 samples/s), two
# sessions there; about one on the AMX box.
max_epochs = 24

# The campaign's fifth phase (issue 26 / 27, session 19), applied over config/campaign_flown.py,
# config/campaign_flown3.py and the phases before. Session 19 found that PX4 v1.16 SIH's flown
# kinemes misread (5 of 9 exact from 4 m) for the distortion inside the kineme's plane and the
# stray left there (docs/sitl/README.md: `readback.py --distortion`), and set the sim's PX4 stray
# to what SIH showed (src/sim/autopilot/px4.rs): the flown recipe (src/dataset/flown.rs) now
# carries it. run_flown3's weights, trained on the milder stray before, read those flights no
# better than the shipped ones (5/9 and 4/9 against 5/9). This phase trains the shipped 3 layers
# on half the paper's data (so its tables hold) and half live_wide_flown.toml (60 % of it flown
# by the PX4 and ArduPilot vehicle models): 30 % of every epoch flown. Not started yet.
out_dir = "campaign/run_stray"
online_shares = (0.5, 0.5)          # train.toml, live_wide_flown.toml (run_flown's 0.6 / 0.4)
online_seed_base = 5_000_000        # run_flown3 drew from 4,000,000 on (24 seeds)
learning_rate = 2e-4                # a fine-tune of trained weights to a shifted mix, as run_flown3
max_epochs = 24                     # one cosine: ~3 min an epoch on the 2-core AMD box (fp32)

# The campaign's fourth phase (issue 27, session 16), applied over config/campaign_flown.py and the
# phases before it. It uses run_flown's data mix (24 % of every epoch flown by the PX4 and ArduPilot
# vehicle models), started from the shipped 3-layer weights (run/best.pt, campaign.START_FROM),
# not from run_flown's 6 layers. run_flown read flown kinemes 3.6 points better in class F1, but
# its 6 layers take about 2.9 ms a window against the target's 2 ms
# (campaign/ship_check_session16.md). The 3 layers keep 1.5 ms.
out_dir = "campaign/run_flown3"
online_seed_base = 4_000_000        # run_flown drew from 3,000,000 on (24 seeds)
learning_rate = 2e-4                # as run_flown: a fine-tune of trained weights to a shifted mix
grow_layers = 0                     # the 3 layers stay 3
# One cosine of 24 epochs: ~3 min an epoch for 3 layers on the 2-core AMD box (fp32)
max_epochs = 24

# The campaign's second phase (issue 13), applied over config/campaign.py (its data mix, validation
# set and recipe stay). The first phase's cosine ended at epoch 280 (best 0.6524 at epoch 264, and
# 0.24 points in its last session). The next-phase study (campaign/next_phase_study_20min/) trained
# on from that best.pt for 20 min each: 6 layers grown from the 3 (grow.py) reached 0.6516 and a
# training loss of 2.06, the same 3 layers 0.6504 and 2.11, so the campaign goes on deeper.
out_dir = "campaign/run_l6"
grow_layers = 6                     # 3 identity layers after the first phase's 3: 333,720 parameters
learning_rate = 3e-4                # the study's restart peak (the first phase's was 1e-3)
online_seed_base = 2_000_000        # sets the first phase never drew (its seeds ended at 1,000,561)
# One cosine of 32 epochs: ~2.4 min an epoch on the AMX box (230 samples/s), so it ends within one
# 90-min session there, and the plateau rule (issue 13) is read at the end of a schedule
max_epochs = 32

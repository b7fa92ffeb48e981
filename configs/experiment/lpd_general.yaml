# @package _global_
# The unrolled model trained on the broad `source=general` scenes (lift_dl/data/general.py), for
# scenes unlike its training data, with 6 refinement stages (lpd_fast has 3). One run from random
# weights, lpd_fast's schedule: 2000 steps of the initialiser (the DANN part) alone, then 1000 of
# the whole model at half the rate:
#   python train.py experiment=lpd_general hydra.run.dir=RUN
#   lift report generalisation --model RUN/checkpoints/best.ckpt --output OUT
# Measured with this schedule split into two runs (a DANN, then the stages from it; docs/learned.md,
# "Six stages"): test split 29.19 dB / 0.790; lead over per-set tuned FISTA-TV: natural +1.33,
# Shepp-Logan -1.31, ellipses -2.82, digits_small_dim -3.21, garments_large_dim +0.38,
# natural_full -0.36 dB (3 stages: +1.08 / -1.39 / -3.22 / -3.64 / -0.20 / -0.54). The issue's
# target, a 3 dB lead on every set, is not met. The one-run form itself was not run.
defaults:
  - lpd_fast
  - override /source: general

model:
  unrolled:
    stages: 6           # 3: 0.08-0.58 dB less on every generalisation set, 0.41 dB on the test split

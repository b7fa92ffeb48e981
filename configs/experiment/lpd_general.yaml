# @package _global_
# The unrolled model trained on the broad `source=general` scenes (lift_dl/data/general.py), for
# scenes unlike its training data: 6 refinement stages (lpd_fast has 3) and the per-frame loss
# (minus the mean per-frame PSNR). One run from random weights, lpd_fast's schedule: 2000 steps
# of the initialiser (the DANN part) alone, then 1000 of the whole model at half the rate:
#   python train.py experiment=lpd_general hydra.run.dir=RUN
#   lift report generalisation --model RUN/checkpoints/best.ckpt --output OUT
# Measured, this command as is (threads=1 data.gen_workers=0 eval.baselines=false; 597 CPU-s,
# 11:06 wall at load 2-4): test split 29.88 dB / 0.803; lead over per-set tuned FISTA-TV
# (lift report generalisation): natural +1.54, Shepp-Logan -1.01, ellipses -2.09,
# digits_small_dim -1.82, garments_large_dim +0.29, natural_full -0.29 dB (the previous 3-stage
# MSE recipe, as two runs from one MSE DANN: +1.08 / -1.39 / -3.22 / -3.64 / -0.20 / -0.54).
# The issue's target, a 3 dB lead on every set, is not met. docs/learned.md, "More stages, a TV
# input, a per-frame loss", compares the variants (two runs: an MSE DANN, then the whole model).
defaults:
  - lpd_fast
  - override /source: general

model:
  unrolled:
    stages: 6           # 3 (MSE): 0.08-0.58 dB less on every generalisation set, 0.41 dB on the test split
trainer:
  image_loss: frame_db  # mse (6 stages): 0.04-1.10 dB less on five sets, 0.18 dB more on garments_large_dim

# @package _global_
# The unrolled model trained on the broad `source=general` scenes (lift_dl/data/general.py), for
# scenes unlike its training data: 6 refinement stages (lpd_fast has 3) that carry 16 memory
# channels from one to the next, and the per-frame loss (minus the mean per-frame PSNR). One run
# from random weights: 2000 steps of the initialiser (the DANN part) alone, as lpd_fast, then 3000
# (lpd_fast: 1000) of the whole model at half the rate:
#   python train.py experiment=lpd_general hydra.run.dir=RUN
#   lift report generalisation --model RUN/checkpoints/best.ckpt --output OUT
# Measured, this command as is (threads=1 data.gen_workers=0 eval.baselines=false, data.dir: the
# shapes-0.25 val/test files of /work/runs/s8/gen6/mem16_long/data, which need
# data.allow_other_source=true; seeds 0 / 1: 1683 / 1716
# CPU-s, 48:36 / 42:57 wall at load 3-7): test split 31.13 / 31.17 dB; lead over per-set tuned
# FISTA-TV (lift report generalisation): natural +2.01 / +1.90, Shepp-Logan -0.17 / -0.30,
# ellipses -0.43 / -0.48, digits_small_dim +1.41 / +1.25, garments_large_dim +1.57 / +1.51,
# natural_full +0.01 / +0.11 dB. The issue's target, a 3 dB lead on every set, is not met.
# docs/learned.md, "Memory, an edge loss, an L1 loss", "Run-to-run spread ...; a 3000-step joint
# phase" and "More flat shapes in the training mix ..." compare the variants.
defaults:
  - lpd_fast
  - override /source: general

source:
  weights:
    shapes: 0.75        # the flat shapes' share doubled, 0.25 -> 0.5 (the other six keep 0.75 between them:
                        # 2/3 of their shares). 0.25 (one run, against seeds 0 / 1 here): mean -0.21 / -0.14 dB
                        # over the six sets, ellipses -0.38 / -0.34, digits_small_dim -0.44 / -0.28, at most
                        # +0.06 on any (natural, natural_full); test split 31.14

model:
  unrolled:
    stages: 6           # 3 (MSE): 0.08-0.58 dB less on every generalisation set, 0.41 dB on the test split
    memory: 16          # 0 (1000 joint steps): 0.01-0.45 dB less on every set, 0.20 dB on the test split, 17 % less CPU
    tv_stages: 0        # 3 (docs/learned.md, "Learned, spatially adaptive TV stages"; fine-tunes of the seed-0 model
                        # only, against the same fine-tune without): +0.04 to +0.20 dB on every set (500 steps, two
                        # seeds), +0.03 to +0.09 (1000, a small start), +52 % onnxruntime time; not trained from random weights;
                        # with 3000 more joint steps at the joint rate: experiment=lpd_general_long (+0.21 to +1.58 dB)
trainer:
  image_loss: frame_db  # mse (6 stages): 0.04-1.10 dB less on five sets; frame_db_l1 or edge_weight=1: 0.2-0.6 dB less on five
  max_epochs: 10        # 5000 steps of 16 pairs; 7 (1500 joint steps): 0.16-1.42 dB less on every set, 48 % less CPU
  initialiser_fraction: 0.4        # int(0.4 x 5000) = the first 2000 steps

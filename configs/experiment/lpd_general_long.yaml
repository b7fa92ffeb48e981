# @package _global_
# The continuation of experiment=lpd_general: 3 learned TV stages (model.unrolled.tv_stages, at 10 x the
# rate) and 3000 more steps of the whole model at the recipe's joint rate (lr 1e-3 x joint_lr_ratio 0.5 =
# 5e-4; a 100-step warm-up for the fresh Adam state, then cosine to 0), from the recipe's best checkpoint,
# on fresh training pairs (seed 3) scored on the recipe's val/test files (data.seed 0). Two commands:
#   python train.py experiment=lpd_general hydra.run.dir=RUN
#   python train.py experiment=lpd_general_long trainer.init_from=RUN/checkpoints/best.ckpt hydra.run.dir=RUN2
# Measured (docs/learned.md, "3000 more joint steps ..."; from /work/runs/s11/mo11/lpd_shapes2x, the seed-0
# recipe run; threads=1 data.gen_workers=0 eval.baselines=false, data.dir: the shapes-0.25 val/test files of
# /work/runs/s8/gen6/mem16_long/data with data.allow_other_source=true): 2969 CPU-s, 1:32:54 wall at load 3-7;
# val PSNR 30.20 -> 31.14, test split 31.13 -> 31.94 dB; lead over per-set tuned FISTA-TV (lift report
# generalisation): natural +2.30, Shepp-Logan +0.25, ellipses +0.41, digits_small_dim +2.99,
# garments_large_dim +1.95, natural_full +0.22 dB (the recipe: +2.01, -0.17, -0.43, +1.41, +1.57, +0.01),
# ahead of every model before it on every set; the issue's 3 dB on every set is still not met.
# model.unrolled.tv_stages=0 (the same 3000 steps without the stages; 2050 CPU-s): 0.09-0.25 dB less on every
# set (+2.19, +0.16, +0.29, +2.75, +1.79, +0.13), test split 31.76. onnxruntime: 1.5 x the recipe's time per
# frame (14.0 against 9.4 ms of CPU at 1 thread, load 3.5-3.9).
defaults:
  - lpd_general

seed: 3                 # fresh training pairs: the recipe's run drew seed 0's
data:
  seed: 0               # the recipe's val/test files
model:
  unrolled:
    tv_stages: 3
trainer:
  init_from: "required: give trainer.init_from=RUN/checkpoints/best.ckpt of an experiment=lpd_general run"
  initialiser_fraction: 0
  max_epochs: 6         # 3000 steps of 16 pairs
  lr_ratios:
    tv_stages: 10       # the new stages at 10 x the rate (5e-3)
optim:
  optimizer:
    lr: 5.0e-4          # the recipe's joint rate
  warmup_steps: 100

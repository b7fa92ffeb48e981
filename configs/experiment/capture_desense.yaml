# @package _global_
# The DANN for the authors' depth-sense camera (Supplementary Note 8 on the real instrument):
#   python train.py experiment=capture_desense hydra.run.dir=RUN
#   python export/export_onnx.py checkpoint=RUN/checkpoints/best.ckpt output=RUN/desense.onnx
#   lift reconstruct --input CAPTURE.mat --calibration Calib_Res.mat --method onnx --model RUN/desense.onnx --output cube.h5
# Pairs are rendered on the fly through the calibrated camera (its masks and sensor
# sampling) with the noise estimated from its captures, and the mix's scattered-light halos
# (glow 0.02). The recipe (session 12): a 3 x 3 U-net head, 26,400 fresh pairs per epoch (158,400,
# 9,900 steps), NHWC weights in training (trainer.channels_last): this command as is took 18 min 28 s
# wall on 2 quiet cores (2,168 user CPU-s, threads=2; without channels_last 20 min 58 s, 2,447 CPU-s).
# Held out, that run: its own 100-frame split 34.82 / 0.881 against tuned FISTA-TV 31.23 / 0.813
# (+3.59 dB); the 300-frame splits of seeds 0 / 1 (train.py ... seed=S data.n_test=300
# data.dir=SPLIT evaluate=RUN/checkpoints/best.ckpt) 34.72 / 33.57 against 31.75 / 30.57
# (+2.97 / +3.01). Replicates of the same recipe (float rounding only, threads=1 or without NHWC):
# +2.995 / +3.08 and +3.11 / +3.14 (seed 0), +2.999 / +3.06 (seed 1); the 1 x 1 head with 24,000
# pairs led by +2.95 / +2.90 (docs/capture.md). Captures (--every 4): helix largest piece 0.99,
# residual 1.25x FISTA-L1's, the DANN alone finds the spot pattern's 9 spots.
# Two pairs per scene (data.scene_reuse=2, data.scene_transforms=all or family) did not gain: -0.57 to
# +0.04 dB paired against these models (sessions 13-14, docs/capture.md).
# On a GPU raise data.n_train and trainer.max_epochs (e.g. data.n_train=50000 trainer.max_epochs=20).
defaults:
  - override /camera: capture_desense
  - override /source: transient_mix
  - override /noise: capture_desense
  - override /model: dann_fast

model:
  unet:
    base_width: 16       # 32 ran 1.8x slower per frame in onnxruntime (27 vs 15 ms under load 17)
    head_kernel: 3       # a 3 x 3 head at 1/4 resolution (1 x 1 with 24,000 pairs: +2.95 / +2.90 dB, session 10)
data:
  n_train: 26400        # fresh pairs per epoch (24,000 with the 1 x 1 head; capture_dof: 24,000)
  n_val: 64
  n_test: 100
  batch_size: 16
  on_the_fly: true
trainer:
  max_epochs: 6
  channels_last: true    # NHWC weights: the head-3 step 112.6 against 123.7 ms wall at 2 threads (session 12)
  checkpoint_every_n_steps: 100
  mc_weight: 0.0         # no consistency term, as experiment=capture_dof
  image_loss: frame_db   # mean per-frame dB error (-PSNR), as experiment=capture_dof
optim:
  optimizer:
    lr: 3.0e-3           # 2e-3 led by 0.2 dB less over both held-out splits (session 9, docs/capture.md)
  warmup_steps: 100
eval:
  fista_weights: [0.001, 0.003, 0.01, 0.03]
  fista_max_iter: 200
  tune_frames: 16
  bar_widths: []
threads: 2

# @package _global_
# The DANN for the authors' depth-sense camera (Supplementary Note 8 on the real instrument):
#   python train.py experiment=capture_desense hydra.run.dir=RUN
#   python export/export_onnx.py checkpoint=RUN/checkpoints/best.ckpt output=RUN/desense.onnx
#   lift reconstruct --input CAPTURE.mat --calibration Calib_Res.mat --method onnx --model RUN/desense.onnx --output cube.h5
# Pairs are rendered on the fly through the calibrated camera (its masks and sensor
# sampling) with the noise estimated from its captures, and the mix's scattered-light halos
# (glow 0.02). The recipe: a 3 x 3 U-net head, NHWC weights in training (trainer.channels_last), and
# since session 15 28,800 fresh pairs per epoch (172,800, 10,800 steps), paid for in part by a cheaper
# batch (noise in one pass, spots/blobs/empty from their 9 Gaussians: rendering -16 % CPU, the step
# about -5 %). Held out on the 300-frame splits of seeds 0 / 1 (train.py ... seed=S data.n_test=300
# data.dir=SPLIT evaluate=RUN/checkpoints/best.ckpt), FISTA-TV tuned to 31.75 / 30.57:
#   seed 0: 34.83 / 33.61 (+3.08 / +3.04) at threads=1, 34.76 / 33.61 (+3.005 / +3.04) for this command
#   as is (28 min 29 s on session 15's machine, whose 2-thread step is 1.5x slower than session 12's);
#   seed 1: 34.97 / 33.91 (+3.21 / +3.34);
#   with 26,400 pairs (session 12, 18 min 28 s on 2 quiet cores): seed 0 +2.97 / +3.01, seed 1
#   +3.00 / +3.06, rounding replicates +2.995 to +3.14 (docs/capture.md).
# Captures (26,400 pairs, --every 4): helix largest piece 0.99, residual 1.25x FISTA-L1's, the DANN
# alone finds the spot pattern's 9 spots.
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
  n_train: 28800        # fresh pairs per epoch (26,400 until session 15; capture_dof: 24,000)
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

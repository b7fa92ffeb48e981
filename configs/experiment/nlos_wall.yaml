# @package _global_
# The wall-cube DANN for NLOS (Supplementary Note 6): instantaneous wall images of random hidden
# scenes (source=nlos_wall) through the 14-view NLOS camera on the 64 x 64 wall grid of
# `lift nlos simulate --grid 64 --views 14`, Poisson noise over the photon levels of a sweep.
#   python train.py experiment=nlos_wall hydra.run.dir=RUN
#   python export/export_onnx.py checkpoint=RUN/checkpoints/best.ckpt output=RUN/nlos_wall.onnx
#   lift nlos reconstruct --input sim.h5 --wall dann --model RUN/nlos_wall.onnx --output hidden.h5
# Other view counts: camera.n_views=7|21|28 (the model only reads data of its own camera).
# 36,000 fresh pairs (6 x 6000); measured: 641 s of CPU (1 thread), 23 min wall at load 5-6;
# test split DANN 28.2 dB / SSIM 0.797 against tuned FISTA-TV 28.0 dB / 0.779 (README, NLOS).
# Rendering the frames costs most of a step: the U-net (depth 3 at 32 x 32) is cheap beside it.
defaults:
  - override /camera: nlos
  - override /source: nlos_wall
  - override /noise: nlos_wall
  - override /model: dann_fast

camera:
  image_size: 64
  n_views: 14
model:
  unet:
    depth: 3
    downscale: 2        # stages at 32 x 32 and below on pixel-unshuffled channels
    base_width: 16
data:
  n_train: 6000         # fresh pairs per epoch, rendered on the fly
  n_val: 64
  n_test: 128
  batch_size: 16
  on_the_fly: true
  gen_workers: 0
trainer:
  max_epochs: 6
  checkpoint_every_n_steps: 100
optim:
  optimizer:
    lr: 2.0e-3
eval:
  fista_weights: [0.003, 0.01, 0.03, 0.1]
  fista_max_iter: 200
  tune_frames: 16
  bar_widths: []
threads: 1

# @package _global_
# Supplementary Note 8: 128 x 128, 48,000 training + 1,000 test images (MNIST- and
# FashionMNIST-like), Adam, batch 16, 5 epochs, the limited-view 7-lenslet camera.
# The paper used real MNIST/FashionMNIST shown on a monitor; `source=mix` mixes the
# synthetic look-alikes (no download); for the real ones see configs/source/mix.yaml.
defaults:
  - override /camera: lift7_limited
  - override /source: mix
  - override /noise: poisson

camera:
  image_size: 128
data:
  n_train: 48000
  n_val: 1000
  n_test: 1000
  batch_size: 16
model:
  unet:
    depth: 4
    base_width: 32
optim:
  optimizer:
    lr: 1.0e-3
  scheduler: cosine
trainer:
  max_epochs: 5
  checkpoint_every_n_steps: 500
eval:
  tune_frames: 100

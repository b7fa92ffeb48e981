# @package _global_
# A few minutes on a laptop CPU (the `make demo` training): 64 x 64, the paper's camera,
# stroke-digit + garment scenes at 100 photons.
defaults:
  - override /camera: lift7_limited
  - override /source: mix
  - override /noise: poisson

camera:
  image_size: 64
data:
  n_train: 3000
  n_val: 100
  n_test: 100
  batch_size: 16
trainer:
  max_epochs: 3
  checkpoint_every_n_steps: 100

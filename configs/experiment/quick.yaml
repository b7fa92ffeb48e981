# @package _global_
# A few minutes on a laptop CPU (the `make demo` training): 64 x 64, the paper's camera,
# stroke-digit + garment scenes at 100 photons. Training pairs are rendered on the fly,
# new ones every epoch (data volume is what the DANN's lead over FISTA-TV depends on);
# the val/test files are generated into the run folder on first use.
defaults:
  - override /camera: lift7_limited
  - override /source: mix
  - override /noise: poisson

camera:
  image_size: 64
data:
  n_train: 3000         # pairs per epoch
  n_val: 100
  n_test: 100
  batch_size: 16
  on_the_fly: true
trainer:
  max_epochs: 4
  checkpoint_every_n_steps: 100
eval:
  fista_weights: [0.001, 0.003, 0.01, 0.03]
  tune_frames: 32

# @package _global_
# The projection ablation on tiny data (3 view counts x 2 angular ranges, 32 x 32):
# a few minutes on 2 CPU cores; checks the sweep -> report path end to end.
#   python train.py -m experiment=ablation_projections_smoke hydra.sweep.dir=DIR
defaults:
  - ablation_projections
  - _self_

camera:
  image_size: 32
model:
  unet:
    depth: 2
    base_width: 8
data:
  n_train: 512
  n_val: 16
  n_test: 32
  batch_size: 16
trainer:
  max_epochs: 2
  checkpoint_every_n_steps: 0
eval:
  fista_weights: [0.003, 0.03]
  fista_max_iter: 200
  tune_frames: 16

hydra:
  sweeper:
    params:
      camera.n_views: 3,7,14
      camera.arrangement: limited,full

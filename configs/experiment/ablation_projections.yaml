# @package _global_
# Supplementary Notes 2.3 and 5.1: how many projections, which angular range.
#   python train.py -m experiment=ablation_projections hydra.sweep.dir=DIR
#   lift report ablation DIR --output OUT
# One job per (n_views, arrangement): each generates its val/test files (the same test
# images for every job: they depend on the seed, not the camera), trains the DANN on
# pairs rendered on the fly and writes DANN / FISTA-TV / FBP metrics to its metrics.json.
# resume=auto makes a re-run of the sweep skip finished jobs and continue broken ones.
# arrangement: limited [-45, 45], full [0, 180) (ideal detector), dove (limited + Dove
# prism: 2n views), rot3 (limited camera turned 3 times: 3n views).
defaults:
  - override /camera: ablation
  - override /source: mix
  - override /noise: poisson
  - override /hydra/launcher: joblib

resume: auto
threads: 1            # torch threads per job; the launcher runs n_jobs jobs side by side
camera:
  image_size: 64
data:
  n_train: 3000
  n_val: 100
  n_test: 100
  on_the_fly: true
  gen_workers: 0      # a launcher's job process cannot start worker processes of its own
trainer:
  max_epochs: 4
  progress: false
eval:
  fista_weights: [0.001, 0.003, 0.01, 0.03]
  tune_frames: 32

hydra:
  sweeper:
    params:
      camera.n_views: 3,5,7,14,21,28
      camera.arrangement: limited,full,dove,rot3
  launcher:
    n_jobs: 2

max_epochs: 5
checkpoint_every_n_steps: 200   # last.ckpt every N optimiser steps (0: epoch ends only)
log_every_n_steps: 20           # TensorBoard train/loss cadence (if tensorboard is installed)
gradient_clip_val: 0.0          # max gradient norm; 0: no clipping
deterministic: true             # torch deterministic algorithms (warn-only)
progress: true                  # tqdm bars
tensorboard: true               # write TensorBoard events when the package is importable

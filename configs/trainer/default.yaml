max_epochs: 5
checkpoint_every_n_steps: 200   # last.ckpt every N optimiser steps (0: epoch ends only)
log_every_n_steps: 20           # TensorBoard train/loss cadence (if tensorboard is installed)
gradient_clip_val: 0.0          # max gradient norm; 0: no clipping
deterministic: true             # torch deterministic algorithms (warn-only)
progress: true                  # tqdm bars
tensorboard: true               # write TensorBoard events when the package is importable
loss: supervised                # supervised (MSE to the images) | measurement_only (lift_dl/train/losses.py)
mc_weight: 0.0                  # supervised: + mc_weight * |g A (f(y) - x)|^2, the error the camera sees
mc_metric: data                 # supervised mc term: data (as above) | image: the image error's row-space part,
                                #   |A^T (A A^T + eps)^-1 A (f(y) - x)|^2 per pixel (mse / frame_db only)
mc_eps: 0.01                    # mc_metric=image: eps = mc_eps x the mean eigenvalue of A A^T
image_loss: mse                 # supervised: mse (over the batch) | frame_db (mean per-frame 10 log10 error: -PSNR)
                                #   | l1 | frame_db_l1 (the same with |error|, 20 log10)
edge_weight: 0.0                # supervised: + edge_weight * the error of the images' forward differences (edges)
init_from: null                 # a checkpoint whose weights start a fresh run (fine-tuning); null: random
initialiser_fraction: 0.0       # model=unrolled: the first int(F x steps) train the initialiser (DANN part) alone
joint_lr_ratio: 1.0             # initialiser_fraction > 0: the LR schedule restarts for the whole model at this x lr
lr_ratios: null                 # {parameter-name prefix: R}: those parameters train at R x lr (e.g. {tv_stages: 10})
channels_last: false            # train with NHWC weights (and so activations): the same model up to float rounding,
                                #   its step faster on a CPU (docs/capture.md); checkpoints and export are unchanged
measurement:                    # trainer.loss=measurement_only: A f(y) ~ y plus equivariance to rotations/shifts
  mc_weight: 10.0               # the data term (mc_metric; with data, 1 let the EI term win over the data)
  ei_weight: 10.0               # |f(A T f(y)) - T f(y)|^2, T a random rotation and shift (docs/learned.md: rounds 3, 4)
  poisson_weight: 0.0           # Poisson negative log-likelihood of the photon counts (needs noise.photons)
  max_shift: 8                  # largest shift of T, pixels
  ei_noise: true                # the measurement of T f(y) gets a fresh draw of the run's noise
  noise_aware: r2r              # r2r: the model sees y + a z, the data term compares with y - z / a
                                #   (Recorrupted-to-Recorrupted, z at the data's noise level): no noise fitting; none: y, y
  r2r_alpha: 0.15               # r2r: the input's noise variance grows by 1 / (1 - r2r_alpha)
  ei_detach: true               # no gradient through T f(y) in the equivariance term (false: through it too)
  support: disc                 # T f(y) cut to the inscribed disc the lenslets see (none: the whole square)
  rotation: any                 # any: uniform angle; quarter: +-90 deg + U(-angle_spread, angle_spread), wedge onto cone
  angle_spread: 45.0            # rotation=quarter: largest offset from +-90 deg
  mirror: false                 # half the transforms also mirror left-right (cone and wedge map to themselves)
  tv_weight: 0.0                # + tv_weight * level * mean |grad f(y)| (a TV prior, level = the frame's mean g y)
  ei_transforms: 3              # transforms of every frame per step (EI batch = ei_transforms x batch; 3 against 1:
                                #   +0.32 dB at 128 px for +91 % user CPU, docs/learned.md round 5)
  ei_spectrum: seen             # all: the EI error everywhere; seen: only at the frequencies of T f(y) that come
                                #   from the views' cone of f(y) (its rotated wedge is no target); wedge: of these
                                #   only the output's missing wedge (the cone is the data term's alone)
  lr_scale: 2.0                 # the learning rate of this training is optim.optimizer.lr times lr_scale
  mc_metric: image              # image: |A^T (A A^T + eps)^-1 (A f(y) - y)|^2 per pixel, the image error in the row
                                #   space of A (eps = mc_eps x mean eigenvalue of A A^T; docs/learned.md round 5);
                                #   data: |g (A f(y) - y)|^2 as above
  mc_eps: 0.01
  ema: 0.0                      # > 0: the EI target comes from a mean teacher, the model's weights averaged
                                #   with this decay per step (0: from the live model)

# Adam (as in the paper); the learning rate follows `scheduler` per optimiser step.
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
  lr: 1.0e-3
  betas: [0.9, 0.999]
  weight_decay: 0.0
  fused: false   # true: torch's fused Adam kernel (CPU or CUDA, torch >= 2.4), the same update up to rounding
scheduler: cosine   # cosine (to min_lr_ratio * lr at the last step) | constant
warmup_steps: 0
min_lr_ratio: 0.0

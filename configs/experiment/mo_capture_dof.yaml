# @package _global_
# Measurement-only fine-tuning of the DOF camera's DANN on the frames of its own captures
# (no ground truth: the loss of lift_dl/train/losses.py, metrics.json gives the data residual):
#   python train.py experiment=mo_capture_dof trainer.init_from=DOF/checkpoints/best.ckpt hydra.run.dir=RUN
#   python export/export_onnx.py checkpoint=RUN/checkpoints/best.ckpt output=RUN/dof_mo.onnx
#   lift report captures --model RUN/dof_mo.onnx --captures ../shared/lift-data/LIF/DOF_Ver --output OUT
# DOF: a model=dann_fast (base width 16) run of experiment=capture_dof. Every time row of every
# capture under data.measurements trains (in photons, lift_dl/data/measured.py).
defaults:
  - override /camera: capture_dof
  - override /noise: capture_dof
  - override /model: dann_fast

model:
  unet:
    base_width: 16
data:
  measurements: ${oc.env:LIFT_DATA,../shared/lift-data}/LIF/DOF_Ver
  n_val: 64              # frames spread over the captures for the per-epoch data residual
  batch_size: 16
trainer:
  loss: measurement_only
  max_epochs: 2
  checkpoint_every_n_steps: 50
  measurement:
    ei_weight: 1.0       # the weight, EI error and learning rate its figures (docs/learned.md) were measured with
    ei_spectrum: all
    lr_scale: 1.0
    mc_metric: data
    ei_transforms: 1
    noise_aware: r2r
    support: disc
    max_shift: 4
optim:
  optimizer:
    lr: 2.0e-4           # the starting model is trained; a small step keeps what it learned
threads: 1

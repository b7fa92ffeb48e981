# @package _global_
# The unrolled model (model=unrolled: the DANN fast model, then 3 data-consistent gradient
# stages) at the paper's 128 x 128, same data as experiment=fast, from random weights in one
# run: the first 2000 steps train the DANN part alone (cheap steps), the last 1000 the whole
# model, its learning-rate schedule restarted at half the rate (README, unrolled model):
#   python train.py experiment=lpd_fast hydra.run.dir=RUN
#   python export/export_onnx.py checkpoint=RUN/checkpoints/best.ckpt output=RUN/lpd.onnx
#   lift report error-runtime --checkpoint RUN/checkpoints/best.ckpt --data RUN/data/test.h5 --output OUT
# Fine-tuning a trained experiment=fast DANN instead: trainer.init_from=FAST/checkpoints/best.ckpt
# trainer.initialiser_fraction=0. model=lpd (learned primal-dual, lift_dl/models/lpd.py) trains
# with the same data (trainer.initialiser_fraction=0: it has no initialiser).
defaults:
  - fast
  - override /model: unrolled

data:
  n_train: 8000         # fresh pairs per epoch, rendered on the fly
trainer:
  max_epochs: 6         # 3000 steps of 16 pairs
  initialiser_fraction: 0.6667   # the first 2000 steps
  joint_lr_ratio: 0.5

# @package _global_
# The unrolled model (model=unrolled: the DANN fast model, then 3 data-consistent gradient
# stages) at the paper's 128 x 128, same data as experiment=fast. Start it from a trained
# experiment=fast checkpoint so the training goes to the stages:
#   python train.py experiment=lpd_fast trainer.init_from=FAST/checkpoints/best.ckpt hydra.run.dir=RUN
#   python export/export_onnx.py checkpoint=RUN/checkpoints/best.ckpt output=RUN/lpd.onnx
#   lift report error-runtime --checkpoint RUN/checkpoints/best.ckpt --data RUN/data/test.h5 --output OUT
# model=lpd (learned primal-dual, lift_dl/models/lpd.py) trains with the same data.
defaults:
  - fast
  - override /model: unrolled

data:
  n_train: 4000         # fresh pairs per epoch, rendered on the fly
optim:
  optimizer:
    lr: 5.0e-4          # the initialiser is already trained
trainer:
  max_epochs: 3

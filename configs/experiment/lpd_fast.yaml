# @package _global_
# The learned primal-dual model at the paper's 128 x 128, same data as experiment=fast:
#   python train.py experiment=lpd_fast hydra.run.dir=RUN
#   python export/export_onnx.py checkpoint=RUN/checkpoints/best.ckpt output=RUN/lpd.onnx
#   lift report error-runtime --checkpoint RUN/checkpoints/best.ckpt --data RUN/data/test.h5 --output OUT
defaults:
  - fast
  - override /model: lpd

data:
  n_train: 4000         # fresh pairs per epoch, rendered on the fly
trainer:
  max_epochs: 5

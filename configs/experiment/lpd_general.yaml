# @package _global_
# The unrolled model of experiment=lpd_fast trained on the broad `source=general` scenes
# (lift_dl/data/general.py), for scenes unlike its training data:
#   python train.py experiment=fast source=general trainer.init_from=FAST/checkpoints/best.ckpt hydra.run.dir=DANN
#   python train.py experiment=lpd_general trainer.init_from=DANN/checkpoints/best.ckpt hydra.run.dir=RUN
#   lift report generalisation --model RUN/checkpoints/best.ckpt --model DANN/checkpoints/best.ckpt --output OUT
defaults:
  - lpd_fast
  - override /source: general

# @package _global_
# The acquisition-loop model at the paper's 128 x 128, trained on a 2-core CPU in about 5 min:
#   python train.py experiment=fast hydra.run.dir=RUN
#   python export/export_onnx.py checkpoint=RUN/checkpoints/best.ckpt output=RUN/dann.onnx
#   lift report error-runtime --checkpoint RUN/checkpoints/best.ckpt --data RUN/data/test.h5 --output OUT
# Without ground truth (docs/learned.md, measurement-only round 5): trainer.loss=measurement_only
# gives 25.33 dB on the test split as it is (2500 steps; seeds 1, 2: 25.42, 25.66; mean 25.47),
# against the supervised 27.02 (27.27 / 27.43 for seeds 0 / 1 at optim.optimizer.lr=2e-3, the rate
# measurement-only training runs at) and tuned FISTA-TV 22.55 (docs/learned.md, session 10).
# model=dann_fast runs the U-net's stages at 32 x 32 and below (configs/model/dann_fast.yaml),
# so onnxruntime reconstructs a frame in well under a millisecond on 2 CPU cores.
defaults:
  - override /camera: lift7_limited
  - override /source: mix
  - override /noise: poisson
  - override /model: dann_fast

camera:
  image_size: 128
data:
  n_train: 8000         # fresh pairs per epoch, rendered on the fly
  n_val: 100
  n_test: 200
  batch_size: 16
  on_the_fly: true
trainer:
  max_epochs: 5
  checkpoint_every_n_steps: 250
eval:
  fista_weights: [0.001, 0.003, 0.01, 0.03]
  tune_frames: 32

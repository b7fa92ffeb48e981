# @package _global_
# The DANN for the authors' DOF camera (Supplementary Note 8 on the real instrument):
#   python train.py experiment=capture_dof hydra.run.dir=RUN
#   python export/export_onnx.py checkpoint=RUN/checkpoints/best.ckpt output=RUN/dof.onnx
#   lift reconstruct --input CAPTURE.mat --calibration Calib_Res.mat --method onnx --model RUN/dof.onnx --output cube.h5
# Pairs are rendered on the fly through the calibrated camera (its masks and sensor
# sampling) with the noise estimated from its captures. The schedule (144,000 fresh pairs,
# 9,000 steps) took 16 min 56 s wall on 2 quiet cores (1,958 user CPU-s, threads=2, load about 1),
# inside the 20-minute budget. Held-out split (one run): DANN 33.56 dB / 0.869 against tuned
# FISTA-TV 30.54 / 0.751 (+3.02 dB); 16,000 pairs per epoch gave 33.39 and 33.29 (+2.85 / +2.75,
# 11 min 26 s quiet); the 30,000-pair, mc_weight 1 recipe 31.66 / 0.851 (+1.12). With the mix's
# scattered-light halo (source glow 0.02, now the default; one run, threads=1, 40 min wall at load
# 3-5, 1,537 user CPU-s): 33.60 / 0.861 on that split (+3.06), 33.54 / 0.865 against 30.25 / 0.739
# on its own split (+3.29); straight-fibre residual 1.49x FISTA's (was 1.52x). A second run, timed
# on 2 quiet cores (threads=2): 16 min 22 s, 1,903 user CPU-s, +3.30 dB (+3.15 on the old split), 1.46x. On a GPU raise
# data.n_train and trainer.max_epochs (e.g. data.n_train=50000 trainer.max_epochs=20).
defaults:
  - override /camera: capture_dof
  - override /source: transient_mix
  - override /noise: capture_dof
  - override /model: dann_fast

model:
  unet:
    base_width: 16       # 32 ran 1.8x slower per frame in onnxruntime (27 vs 15 ms under load 17)
data:
  n_train: 24000        # fresh pairs per epoch (was 5,000, then 16,000)
  n_val: 64
  n_test: 100
  batch_size: 16
  on_the_fly: true
trainer:
  max_epochs: 6
  channels_last: true    # NHWC weights: 95.9 against 102.2 ms wall per step at 2 threads (session 13); this command 16 min 41 s quiet
  checkpoint_every_n_steps: 100
  mc_weight: 0.0         # no |g A (f(y) - x)|^2 term: 1.0 cost 0.6 dB at 8,000 pairs, and the captures'
                         # residual is no higher without it (helix / straight fibre 1.36x / 1.55x FISTA's;
                         # the 30,000-pair model with it 1.37x / 1.59x)
  image_loss: frame_db   # mean per-frame dB error (-PSNR): sparse frames count as much as dense ones
optim:
  optimizer:
    lr: 2.0e-3
eval:
  fista_weights: [0.001, 0.003, 0.01, 0.03]
  fista_max_iter: 200
  tune_frames: 16
  bar_widths: []
threads: 2

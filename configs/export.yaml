# ONNX export of a trained DANN (export/export_onnx.py).
defaults:
  - _self_
  - override hydra/job_logging: stdout   # log to the terminal, no export_onnx.log in the working folder
  - override hydra/hydra_logging: none
checkpoint: null     # DIR/checkpoints/best.ckpt
output: null         # DIR/dann.onnx
layout: sinogram     # sinogram: (frames, V, B); sensor: (frames, sensor_length)
verify_data: null    # optional dataset .h5 whose frames verify the export (not `data`: that is a config group)
frames: 32
atol: 1.0e-4
hydra:
  run:
    dir: .
  output_subdir: null
  job:
    chdir: false

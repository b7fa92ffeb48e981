# `lift run scene=SCENE input=... [calibration=...] [method=...] output=DIR [--dry-run]`
# (lift_dl/scenes). The scene group sets `scene_name` and its ordered `stages` (true = on);
# `+stages.NAME=true|false` switches one, `rows=a:b` crops the capture in time. The option
# blocks below belong to the stages of the same name; a scene overrides what differs.
defaults:
  - _self_
  - scene: auto

input: ???
output: ???
calibration: null       # Calib_Res .mat (default: the capture's own)
geometry: null          # camera .yaml/.json of a frames input .npy/.h5/.tif (default: an .h5's own)
method: fista           # fista | fbp | onnx | torch (reconstruct, wall and focal-stack stages)
model_path: null        # .onnx or checkpoint for method onnx | torch (`model` is train.py's group)
rows: null              # time rows a:b of the capture (python slice), default all
threads: 1              # torch CPU threads
progress: true

refocus:
  shear: null           # a number fixes the shear; null: the shear whose views agree best
reconstruct:
  iterations: null      # default 50 for one line, 30 for a transient capture
  reg: l1               # l1 | tv | none (fista)
  weight: 1.0e-3
  chunk: 64
  support: disc         # disc | none
  all_frames: false     # true: every frame; false: signal-free frames are zeros, unsolved (lift_dl.infer.lit)
deconvolve:
  iterations: 10        # Richardson-Lucy (the authors use 10)
depth:
  planes: 7             # focal planes spanning the calibration's cntx_depth shears
  measure: sml
  window: 5
  denoise: none         # none | gaussian | bm3d
  fusion: graphcut      # argmax | graphcut | layered
  min_confidence: 0.05
  stack: false          # keep the (T, D, N, N) focal stack in depth.h5
  chunk: 8
  iterations: null      # FISTA iterations per plane (default as reconstruct)
wall:
  weight: 0.02          # FISTA-TV per time bin
  iterations: 50
phasor:
  method: rsd           # rsd | backprojection
  coherence: false
  wavelength: 8.0       # voxel sizes
  cycles: 3.0
  voxel_mm: 6.0
  shape: [100, 100, 100]
  depth_start: null     # m from the wall; default one voxel

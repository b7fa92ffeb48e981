# Train a DANN (Supplementary Note 8): python train.py experiment=quick
# Groups: camera/ source/ noise/ data/ model/ optim/ trainer/ experiment/ (an experiment overrides the others).
defaults:
  - _self_
  - camera: lift7_limited
  - source: mix
  - noise: poisson
  - data: synthetic
  - model: dann
  - optim: adam
  - trainer: default
  - experiment: null

seed: 0
threads: null       # torch CPU threads for this run (null: torch's default)
device: auto        # auto (CUDA when present, else CPU) | cpu | cuda | cuda:N
resume: null        # null: fresh run | auto: continue run_dir's checkpoints/last.ckpt | path/to/file.ckpt
evaluate: null      # path/to/file.ckpt: train nothing; that model, tuned FISTA-TV and FBP on this run's splits
run_dir: ${hydra:runtime.output_dir}

eval:               # final test-split comparison -> metrics.json
  baselines: true   # also FISTA-TV (weight tuned on validation) and FBP
  fista_weights: [0.001, 0.003, 0.01, 0.03, 0.1]
  fista_max_iter: 1000
  fista_tol: 1.0e-4 # FISTA runs each frame until its relative change is below this
  tune_frames: 64   # validation frames used to pick the FISTA weight
  batch_size: 64    # frames per batch for every method (timings use it too)
  bar_widths: [1, 2, 3, 4, 5, 6]  # 3-bar resolution elements (widths > N/10 are skipped); [] to skip

hydra:
  output_subdir: null   # .hydra/ is written by the run once it is accepted (lift_dl/train/record.py)
  run:
    dir: outputs/train/${now:%Y-%m-%d}/${now:%H-%M-%S}
  sweep:
    dir: multirun/train/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false

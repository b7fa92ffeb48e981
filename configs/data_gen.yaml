# Dataset generation: python data_gen/generate.py source=mix camera=lift7_limited noise.photons=100 ...
# Writes <output>/{train,val,test}.h5 (format: lift_dl/data/store.py).
defaults:
  - camera: lift7_limited
  - source: mnist_style
  - noise: poisson
  - _self_
  - override hydra/job_logging: stdout
  - override hydra/hydra_logging: none

n_train: 48000        # the paper's training set size (Supplementary Note 8)
n_val: 1000
n_test: 1000
splits: [train, val, test]
seed: 0
output: data/${source.name}_${oc.select:camera.preset,${oc.select:camera.name,custom}}_N${camera.image_size}  # no preset: the camera's name
batch_size: 512       # samples per vectorised block (part of the config: changes the streams)
workers: 2            # single-threaded processes rendering blocks (0: in this process)
sensor_lines: false   # also store the raw sensor lines
progress: true

hydra:
  output_subdir: null  # no .hydra/ folder next to the data
  run:
    dir: .

# SLURM through Hydra's submitit launcher (pip install -e '.[slurm]'):
#   python train.py -m experiment=ablation_projections hydra/launcher=slurm \
#       hydra.launcher.partition=gpu hydra.sweep.dir=DIR
# One SLURM job per sweep job; each writes its own folder under DIR.
defaults:
  - submitit_slurm

timeout_min: 240
cpus_per_task: 8
gpus_per_node: 1
tasks_per_node: 1
mem_gb: 32
nodes: 1
array_parallelism: 32

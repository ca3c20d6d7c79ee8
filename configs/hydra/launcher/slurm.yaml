# SLURM cluster (needs the [cluster] extra): python train/critic.py -m hydra/launcher=slurm ...
# Adjust partition / account / time to your cluster; every multirun job becomes one SLURM job.
defaults:
  - submitit_slurm

timeout_min: 30
cpus_per_task: 2
mem_gb: 4
nodes: 1
tasks_per_node: 1
partition: null
additional_parameters: {}
submitit_folder: ${hydra.sweep.dir}/.submitit/%j

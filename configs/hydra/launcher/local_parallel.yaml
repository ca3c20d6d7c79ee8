# Parallel local jobs (needs the [cluster] extra): python train/critic.py -m hydra/launcher=local_parallel ...
defaults:
  - joblib

n_jobs: 2          # this machine has 2 cores; raise it on a bigger one
backend: loky

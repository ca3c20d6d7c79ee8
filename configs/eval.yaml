# Evaluation entry point: python eval/evaluate.py experiment=<name> [overrides]
# Each experiment (configs/experiment/) composes its own schema (its class's Config, settling.tasks.<task>.experiment):
# only the keys it reads exist, every one is typed and checked, and a typo is an error.
defaults:
  - _self_
  - experiment: paper

hydra:
  run:
    dir: runs/${name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/multirun/${name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
  job:
    config:
      override_dirname:   # multirun job folders are named after their overrides, less the paths
        exclude_keys: [task.data.cache_dir, models_dir, hydra.run.dir, hydra.sweep.dir]
    chdir: false

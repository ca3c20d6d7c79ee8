# Train any model on any task: python train/train.py task=<task> model=<model> [overrides]
# task: configs/task/, model: configs/model/, trainer: configs/trainer/ (settling.learning.loop.TrainerConfig).
defaults:
  - /schema@_global_: train
  - task: geometric
  - model: mlp_proposal
  - trainer: default
  - _self_
  - override hydra/job_logging: default

_target_: settling.experiments.train.Train

hydra:
  run:
    dir: runs/train/${hydra:runtime.choices.task}_${hydra:runtime.choices.model}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/multirun/train/${hydra:runtime.choices.task}_${hydra:runtime.choices.model}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
  job:
    config:
      override_dirname:
        exclude_keys: [task.data.cache_dir, hydra.run.dir, hydra.sweep.dir]
    chdir: false

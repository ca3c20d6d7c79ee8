# The MDN on the paper's task, fitted by likelihood to the proposal's demonstrations (draws from
# both designated modes): python train/train.py model=mdn [overrides]
defaults:
  - train_demonstration_schema
  - _self_
  - override hydra/job_logging: default

name: train_mdn
seed: 0
model:
  _target_: settling.learning.models.MDNProposal
  n_features: 2
  n_waypoints: 40
  components: 4
  hidden: 64
  depth: 2
  sigma_min: 0.01
trainer:
  steps: 1500
  batch_size: 256
  lr: 1.0e-3

hydra:
  help:   # the training configs compose no groups: list the config only (not the eval groups)
    template: |-
      ${hydra.help.header}
      == Config ==
      Override anything in the config (key=value); python train/train.py model=<proposal|critic|mdn|ddpm|ibc>
      picks the model.

      $CONFIG

      ${hydra.help.footer}
  run:
    dir: runs/${name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/multirun/${name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
  job:
    config:
      override_dirname:   # multirun job folders are named after their overrides, less the paths
        exclude_keys: [data.cache_dir, slalom.cache_dir, slalom.models_dir, proposal_ckpt, critic_ckpt, mdn_ckpt,
                       ddpm_ckpt, ibc_ckpt, hydra.run.dir, hydra.sweep.dir]

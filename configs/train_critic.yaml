# Train the MLP energy critic with the margin loss: python train/critic.py [overrides]
defaults:
  - train_critic_schema
  - _self_
  - override hydra/job_logging: default

seed: 0
model:
  _target_: settling.learning.models.MLPCritic
  hidden: 128
  depth: 3
  activation: silu
critic:
  margin: 1.0
  energy_reg: 0.01
  grad_reg: 0.1
  hard_negatives: false
trainer:
  steps: 1500
  batch_size: 512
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
    dir: runs/train_critic/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/multirun/train_critic/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.override_dirname}
  job:
    config:
      override_dirname:   # multirun job folders are named after their overrides, less the paths
        exclude_keys: [data.cache_dir, slalom.cache_dir, slalom.models_dir, proposal_ckpt, critic_ckpt, mdn_ckpt,
                       ddpm_ckpt, ibc_ckpt, hydra.run.dir, hydra.sweep.dir]

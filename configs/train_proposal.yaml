# Train the MLP proposal with squared loss: python train/proposal.py [overrides]
defaults:
  - train_proposal_schema
  - _self_
  - override hydra/job_logging: default

seed: 0
model:
  _target_: settling.learning.models.MLPProposal
  hidden: 64
  depth: 2
  activation: silu
trainer:
  steps: 1500
  batch_size: 256
  lr: 1.0e-3

hydra:
  run:
    dir: runs/train_proposal/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: runs/multirun/train_proposal/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}

# @package _global_
# The learned test on the paper's task: python eval/evaluate.py experiment=learned [train_seed=S]
# Trains (or reuses, models_dir=DIR; or loads, models.<name>.checkpoint=PATH) the MLP proposal `mse`, the
# critic `critic` and the samplers' models, then runs the grid and the samplers on the same contexts.
# Schema: settling.experiments.learned.LearnedConfig.
defaults:
  - /schema@_global_: learned
  - /task@task: geometric
  - /operator@operator: paper
  - /model@models.mse.model: mlp_proposal
  - /model@models.critic.model: mlp_critic
  - /model@models.mdn.model: mdn
  - /model@models.ddpm.model: ddpm
  - /model@models.ibc.model: ibc
  - /model@models.flow.model: flow
  - /method@methods.mdn_best: mdn_best
  - /method@methods.mdn_sample: mdn_sample
  - /method@methods.ddpm: ddpm
  - /method@methods.ibc: ibc
  - /method@methods.settle_mdn_critic: settle_mdn_critic
  - /method@methods.flow: flow
  - _self_

name: learned
_target_: settling.experiments.learned.run
samplers: [mdn_best, mdn_sample, ddpm, ibc, flow, settle_mdn_critic]
models:                       # how each model trains (settling.learning.loop.TrainerConfig)
  mse: {trainer: {steps: 1500, batch_size: 256}}
  critic: {trainer: {steps: 1500, batch_size: 512}}
  mdn: {trainer: {steps: 1500, batch_size: 256}}
  ddpm: {trainer: {steps: 3000, batch_size: 256}}
  ibc: {trainer: {steps: 1000, batch_size: 128}}
  flow: {trainer: {steps: 3000, batch_size: 256}}
methods:
  settle_mdn_critic:
    operator:
      lr: ${operator.lr}      # the paper task's critic settles at the operator's own step size

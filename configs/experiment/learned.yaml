# @package _global_
# The learned test on the paper's task: python eval/evaluate.py experiment=learned [train_seed=S]
# Trains (or reuses, models_dir=DIR; or loads, models.<name>.checkpoint=PATH) the MLP proposal `mse`, the
# critic `critic` and the samplers' models, then runs the grid and the samplers on the same contexts.
# Schema: settling.tasks.geometric.learned.LearnedConfig.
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
  - /method@methods.predict-mdn-flat: predict-mdn-flat
  - /method@methods.sample-mdn-flat: sample-mdn-flat
  - /method@methods.sample-ddpm-flat: sample-ddpm-flat
  - /method@methods.sample-ibc-flat: sample-ibc-flat
  - /method@methods.settle-mdn-critic-fixed-flat: settle-mdn-critic-fixed-flat
  - /method@methods.sample-flow-flat: sample-flow-flat
  - _self_

name: learned
_target_: settling.tasks.geometric.learned.Learned
samplers: [predict-mdn-flat, sample-mdn-flat, sample-ddpm-flat, sample-ibc-flat, sample-flow-flat,
           settle-mdn-critic-fixed-flat]
models:                       # how each model trains (settling.learning.loop.TrainerConfig)
  mse: {trainer: {steps: 1500, batch_size: 256}}
  critic: {trainer: {steps: 1500, batch_size: 512}}
  mdn: {trainer: {steps: 1500, batch_size: 256}}
  ddpm: {trainer: {steps: 3000, batch_size: 256}}
  ibc: {trainer: {steps: 1000, batch_size: 128}}
  flow: {trainer: {steps: 3000, batch_size: 256}}
methods:
  settle-mdn-critic-fixed-flat:
    operator:
      lr: ${operator.lr}      # the paper task's critic settles at the operator's own step size

# @package _global_
# The planar arm, the proof that a task lives in one folder: python eval/evaluate.py experiment=arm [key=value ...]
# Plans the demonstrations, trains every model family the methods of `run` need (the MSE proposal, the MDN, DDPM,
# flow matching, IBC, the compositional critic) into <run>/models (or reuses models_dir), and runs every kind of
# method on the same contexts per K, scored by the task's judge.
# Schema: settling.tasks.arm.experiment.ArmExperimentConfig (--help lists every key).
defaults:
  - /schema@_global_: arm
  - /task@task: arm
  - /operator@operator: arm
  - /model@models.mse_set.model: mlp_proposal
  - /model@models.mdn_set.model: mdn
  - /model@models.ddpm_set.model: ddpm
  - /model@models.flow_set.model: flow
  - /model@models.ibc_set.model: ibc
  - /model@models.comp_critic.model: disc_critic
  - /method@methods.predict-mse: predict-mse
  - /method@methods.predict-mdn: predict-mdn
  - /method@methods.sample-mdn: sample-mdn
  - /method@methods.sample-ddpm: sample-ddpm
  - /method@methods.sample-ddpm-best8: sample-ddpm-best8
  - /method@methods.sample-ddpm-guided-comp: sample-ddpm-guided-comp
  - /method@methods.sample-flow: sample-flow
  - /method@methods.sample-ibc: sample-ibc
  - /method@methods.settle-mse-comp-tol: settle-mse-comp-tol
  - /method@methods.settle-mdn16-comp-tol: settle-mdn16-comp-tol
  - /method@methods.settle-mdn16-comp-k12: settle-mdn16-comp-k12
  - /method@methods.settle-mse-analytic-fixed: settle-mse-analytic-fixed
  - /method@methods.settle-mdn8-analytic-fixed: settle-mdn8-analytic-fixed
  - _self_

name: arm
_target_: settling.tasks.arm.experiment.Arm
threads: 1       # the arm's tensors are small: one thread is faster than two on a shared machine
run: [predict-mse, predict-mdn, sample-mdn, sample-ddpm, sample-ddpm-best8, sample-ddpm-guided-comp, sample-flow,
      sample-ibc, settle-mse-comp-tol, settle-mdn16-comp-tol, settle-mdn16-comp-k12, settle-mse-analytic-fixed,
      settle-mdn8-analytic-fixed]
models:          # every model reads the discs through the set encoder, beside start and goal
  mse_set: {model: {hidden: 128, depth: 3, encoder: set}, trainer: {steps: 3000}}
  mdn_set: {model: {components: 8, hidden: 128, depth: 3, encoder: set}, trainer: {steps: 3000}}
  ddpm_set: {model: {diffusion_steps: 100, hidden: 256, depth: 3, encoder: set}, trainer: {steps: 8000}}
  flow_set: {model: {hidden: 256, depth: 3, encoder: set}, trainer: {steps: 8000}}
  ibc_set: {model: {encoder: set}, trainer: {steps: 2000, batch_size: 128}}
  comp_critic:
    trainer: {steps: 2000, batch_size: 128}
    mining: {method: settle-mse-comp-tol, every: 500, contexts: 128, slot: random}
methods:         # the shared method files on this task's models; one config each was run here (trials: 1)
  predict-mse: {trials: 1}
  predict-mdn: {model: mdn_set, trials: 1}
  sample-mdn: {model: mdn_set, trials: 1}
  sample-ddpm: {trials: 1}
  sample-ddpm-best8: {trials: 1}
  sample-ddpm-guided-comp: {trials: 1}
  sample-flow: {trials: 1}
  sample-ibc: {trials: 1}
  settle-mse-comp-tol: {trials: 1}
  settle-mdn16-comp-tol: {trials: 1}
  settle-mdn16-comp-k12: {trials: 1}
compute_sweep: {sample_steps: [1, 10, 50], starts: [1, 4, 16], settle_fractions: [0.25, 1.0], small: []}

# @package _global_
# The many-mode slalom follow-up: python eval/evaluate.py experiment=slalom [slalom.<key>=...]
# Trains every learned model the methods need into <run>/models (or reuses slalom.models_dir),
# then runs every method of slalom.run on the same contexts, scored by the task's rule.
# A method is one file of configs/method/, listed here under the name the report uses.
defaults:
  - /method@slalom.methods.mse: mse
  - /method@slalom.methods.mdn_best: mdn_best
  - /method@slalom.methods.mdn_sample: mdn_sample
  - /method@slalom.methods.ddpm: ddpm
  - /method@slalom.methods.ibc: ibc
  - /method@slalom.methods.settle_mse_critic: settle_mse_critic
  - /method@slalom.methods.settle_mdn_critic: settle_mdn_critic
  - /method@slalom.methods.settle_mse_analytic: settle_mse_analytic
  - /method@slalom.methods.mse_set: mse_set
  - /method@slalom.methods.mdn_set_best: mdn_set_best
  - /method@slalom.methods.mdn_set_sample: mdn_set_sample
  - /method@slalom.methods.ddpm_set: ddpm_set
  - /method@slalom.methods.ibc_set: ibc_set
  - /method@slalom.methods.ddpm_set_best_x8: ddpm_set_best_x8
  - /method@slalom.methods.settle_mse_set_comp: settle_mse_set_comp
  - /method@slalom.methods.settle_mdn_set_comp_x4: settle_mdn_set_comp_x4
  - /method@slalom.methods.settle_mdn_set_comp_x8: settle_mdn_set_comp_x8
  - /method@slalom.methods.settle_mdn_set_comp_x16: settle_mdn_set_comp_x16
  - /method@slalom.methods.settle_ddpm_set_comp_x4: settle_ddpm_set_comp_x4
  - /method@slalom.methods.settle_mdn_set_analytic_x8: settle_mdn_set_analytic_x8
  - /method@slalom.methods.settle_mse_set_analytic: settle_mse_set_analytic

name: slalom
runner:
  _target_: settling.experiments.slalom.run
  _partial_: true
# The one operator config, at the slalom settings: a stiff barrier (stable below lr ~0.006), no
# anchor, the tie-break drawn from each (method, K, draw)'s own generator.
operator:
  steps: 200
  lr: 0.004
  sigma: 0.1
  clip: 5.0
  lam_anchor: 0.0
  anchor_to: proposal
  tie_break: generator

# @package _global_
# The many-mode slalom follow-up: python eval/evaluate.py experiment=slalom [key=value ...]
# Trains every learned model the methods of `run` need into <run>/models (or reuses models_dir), then runs
# every method on the same contexts, scored by the task's rule. A method is one file of configs/method/,
# a model one of configs/model/, each listed here under the name the report uses.
# Schema: settling.experiments.slalom.SlalomExperimentConfig (--help lists every key).
defaults:
  - /schema@_global_: slalom
  - /task@task: slalom
  - /operator@operator: slalom
  - /model@models.mse_set.model: mlp_proposal
  - /model@models.comp_critic.model: comp_critic
  - /model@models.mdn_set.model: mdn
  - /model@models.mdn_best_set.model: mdn
  - /model@models.mdn_sample_set.model: mdn
  - /model@models.ddpm_set.model: ddpm
  - /model@models.ibc_set.model: ibc
  - /model@models.flow_set.model: flow
  - /model@models.potential_set.model: potential_diffusion
  - /method@methods.mse_set: mse_set
  - /method@methods.mdn_set_best: mdn_set_best
  - /method@methods.mdn_set_sample: mdn_set_sample
  - /method@methods.ddpm_set: ddpm_set
  - /method@methods.ibc_set: ibc_set
  - /method@methods.flow_set: flow_set
  - /method@methods.potential_diffusion: potential_diffusion
  - /method@methods.ddpm_guided: ddpm_guided
  - /method@methods.ddpm_set_best_x8: ddpm_set_best_x8
  - /method@methods.settle_mdn_set_comp_x4_conv: settle_mdn_set_comp_x4_conv
  - /method@methods.settle_mdn_set_comp_conv: settle_mdn_set_comp_conv
  - /method@methods.settle_mse_set_comp_conv: settle_mse_set_comp_conv
  - /method@methods.settle_mdn_set_comp_x16: settle_mdn_set_comp_x16
  - /method@methods.settle_mdn_set_analytic_x8: settle_mdn_set_analytic_x8
  - /method@methods.settle_mse_set_analytic: settle_mse_set_analytic
  - _self_

name: slalom
_target_: settling.experiments.slalom.run
# Every learned model here reads the obstacles through the same set encoder (a fair comparison, and
# defined for any K): the baselines, then Settling on the compositional critic (single start, the paper's
# form, and multi-start), then the same starts on the analytic energy (the ceiling).
# It lists only the models and methods it runs (and the critic's mining method); experiment=slalom_full adds the
# flat-MLP versions of the baselines and of Settling and the rest (IBC's released recipes, the few-start rows).
run: [mse_set, mdn_set_best, mdn_set_sample, ddpm_set, ddpm_set_best_x8, ddpm_guided, potential_diffusion, flow_set,
      ibc_set, settle_mse_set_comp_conv, settle_mdn_set_comp_conv, settle_mdn_set_comp_x16, settle_mse_set_analytic,
      settle_mdn_set_analytic_x8]
models:          # each model's sizes (configs/model/) and training (settling.learning.loop.TrainerConfig)
  mse_set: {model: {hidden: 128, depth: 3, encoder: set}, trainer: {steps: 5000}}
  comp_critic:   # the margin loss, negatives mined where the 4-start converged runs end, no denoising term (chosen
                 # on validation seeds over 9 critic configs, t0-t4 and c1-c5 of docs/slalom.md: c4)
    model: {dsm_weight: 0.0}
    trainer: {steps: 4000, batch_size: 128}
    mining: {method: settle_mdn_set_comp_x4_conv, every: 500, contexts: 256, slot: random}
  mdn_set: {model: {components: 8, hidden: 128, depth: 3, encoder: set}, trainer: {steps: 8000}}  # Settling's starts
  # The baselines' own MDNs, each its rows' winner of 5 trials on validation seeds (docs/slalom.md):
  mdn_best_set: {model: {components: 16, hidden: 128, depth: 3, encoder: set}, trainer: {steps: 8000}}
  mdn_sample_set: {model: {components: 8, hidden: 256, depth: 3, encoder: set}, trainer: {steps: 8000}}
  ddpm_set: {model: {diffusion_steps: 200, hidden: 512, depth: 3, encoder: set}, trainer: {steps: 60000}}  # 5 trials
  ibc_set: {model: {near_fraction: 0.25, encoder: set}, trainer: {steps: 2000, batch_size: 128}}
  flow_set: {model: {hidden: 256, depth: 3, encoder: set}, trainer: {steps: 32000}}  # 5 trials
  potential_set: {trainer: {steps: 64000}}   # 5 trials; 32k -> 64k: 121 -> 130 of 200, flattening (docs/slalom.md)

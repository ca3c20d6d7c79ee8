# @package _global_
# The many-mode slalom follow-up: python eval/evaluate.py experiment=slalom [key=value ...]
# Trains every learned model the methods of `run` need into <run>/models (or reuses models_dir), then runs
# every method on the same contexts, scored by the task's rule. A method is one file of configs/method/,
# a model one of configs/model/, each listed here under the name the report uses.
# Schema: settling.tasks.slalom.experiment.SlalomExperimentConfig (--help lists every key).
defaults:
  - /schema@_global_: slalom
  - /task@task: slalom
  - /operator@operator: slalom
  - /model@models.mse_set.model: mlp_proposal
  - /model@models.comp_critic.model: comp_critic
  - /model@models.mdn_set.model: mdn
  - /model@models.mdn_set_k16.model: mdn
  - /model@models.mdn_set_w256.model: mdn
  - /model@models.ddpm_set.model: ddpm
  - /model@models.ibc_set.model: ibc
  - /model@models.flow_set.model: flow
  - /model@models.potential_set.model: potential_diffusion
  - /method@methods.predict-mse: predict-mse
  - /method@methods.predict-mdn: predict-mdn
  - /method@methods.sample-mdn: sample-mdn
  - /method@methods.sample-ddpm: sample-ddpm
  - /method@methods.sample-ibc: sample-ibc
  - /method@methods.sample-flow: sample-flow
  - /method@methods.sample-potential: sample-potential
  - /method@methods.sample-ddpm-guided-comp: sample-ddpm-guided-comp
  - /method@methods.sample-ddpm-best8: sample-ddpm-best8
  - /method@methods.settle-mdn4-comp-tol: settle-mdn4-comp-tol
  - /method@methods.settle-ddpm16-comp-tol: settle-ddpm16-comp-tol
  - /method@methods.settle-mse-comp-tol: settle-mse-comp-tol
  - /method@methods.settle-ddpm16-comp-k12: settle-ddpm16-comp-k12
  - /method@methods.settle-ddpm16-analytic-fixed: settle-ddpm16-analytic-fixed
  - /method@methods.settle-mse-analytic-fixed: settle-mse-analytic-fixed
  - _self_

name: slalom
_target_: settling.tasks.slalom.experiment.Slalom
# Every learned model here reads the obstacles through the same set encoder (a fair comparison, and
# defined for any K): the baselines, then Settling on the compositional critic (single start, the paper's
# form, and multi-start from DDPM's starts, the source validation picked), then the analytic energy from those
# starts' sources (the constraint known).
# It lists only the models and methods it runs (and the critic's mining method); experiment=slalom_full adds the
# flat-MLP versions of the baselines and of Settling and the rest (IBC's released recipes, the few-start rows).
run: [predict-mse, predict-mdn, sample-mdn, sample-ddpm, sample-ddpm-best8, sample-ddpm-guided-comp,
      sample-potential, sample-flow, sample-ibc, settle-mse-comp-tol, settle-ddpm16-comp-tol, settle-ddpm16-comp-k12,
      settle-mse-analytic-fixed, settle-ddpm16-analytic-fixed]
models:          # each model's sizes (configs/model/) and training (settling.learning.loop.TrainerConfig)
  mse_set: {model: {hidden: 128, depth: 3, encoder: set}, trainer: {steps: 5000}}
  comp_critic:   # the margin loss, negatives mined where the 4-start converged runs end, no denoising term (chosen
                 # on validation seeds over 9 critic configs, t0-t4 and c1-c5 of docs/slalom.md: c4)
    model: {dsm_weight: 0.0}
    trainer: {steps: 4000, batch_size: 128}
    mining: {method: settle-mdn4-comp-tol, every: 500, contexts: 256, slot: random}
  mdn_set: {model: {components: 8, hidden: 128, depth: 3, encoder: set}, trainer: {steps: 8000}}  # the mining's starts
  # The baselines' own MDNs, each its rows' winner of 5 trials on validation seeds (docs/slalom.md):
  mdn_set_k16: {model: {components: 16, hidden: 128, depth: 3, encoder: set}, trainer: {steps: 8000}}
  mdn_set_w256: {model: {components: 8, hidden: 256, depth: 3, encoder: set}, trainer: {steps: 8000}}
  ddpm_set: {model: {diffusion_steps: 200, hidden: 512, depth: 3, encoder: set}, trainer: {steps: 60000}}  # 5 trials
  # (ddpm_set also draws Settling's starts: validation chose them over the MDN's, docs/slalom.md)
  ibc_set: {model: {near_fraction: 0.25, encoder: set}, trainer: {steps: 2000, batch_size: 128}}
  flow_set: {model: {hidden: 256, depth: 3, encoder: set}, trainer: {steps: 32000}}  # 5 trials
  potential_set: {trainer: {steps: 64000}}   # 5 trials; 32k -> 64k: 121 -> 130 of 200, flattening (docs/slalom.md)
# Every row that picks among starts ranks them by its energy's largest single term (`select: [max_term]`; a
# tie, such as two starts no term penalises, by draw order): the compositional critic's (obstacle, waypoint)
# potential, chosen on validation seeds over the lowest energy (docs/slalom.md, "The selection rule"), and, so
# that the comparison has one rule, the analytic barrier's (waypoint, obstacle) term. The critic's mining method
# keeps the lowest energy (it trains the critic).
methods:
  settle-ddpm16-comp-tol: {select: [max_term]}
  settle-ddpm16-comp-k12: {select: [max_term]}
  sample-ddpm-best8: {select: [max_term]}
  settle-ddpm16-analytic-fixed: {select: [max_term]}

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
  - /model@models.mse.model: mlp_proposal
  - /model@models.mse_set.model: mlp_proposal
  - /model@models.critic.model: mlp_critic
  - /model@models.comp_critic.model: comp_critic
  - /model@models.mdn.model: mdn
  - /model@models.mdn_set.model: mdn
  - /model@models.mdn_best_set.model: mdn
  - /model@models.mdn_sample_set.model: mdn
  - /model@models.ddpm.model: ddpm
  - /model@models.ddpm_set.model: ddpm
  - /model@models.ibc.model: ibc
  - /model@models.ibc_set.model: ibc
  - /model@models.ibc_langevin_set.model: ibc
  - /model@models.ibc_dfo_set.model: ibc
  - /model@models.flow_set.model: flow
  - /model@models.potential_set.model: potential_diffusion
  - /method@methods.mse: mse
  - /method@methods.mdn_best: mdn_best
  - /method@methods.mdn_sample: mdn_sample
  - /method@methods.ddpm: ddpm
  - /method@methods.ibc: ibc
  - /method@methods.settle_mse_critic: settle_mse_critic
  - /method@methods.settle_mdn_critic: settle_mdn_critic
  - /method@methods.settle_mse_analytic: settle_mse_analytic
  - /method@methods.mse_set: mse_set
  - /method@methods.mdn_set_best: mdn_set_best
  - /method@methods.mdn_set_sample: mdn_set_sample
  - /method@methods.ddpm_set: ddpm_set
  - /method@methods.ibc_set: ibc_set
  - /method@methods.ibc_langevin: ibc_langevin
  - /method@methods.ibc_dfo: ibc_dfo
  - /method@methods.flow_set: flow_set
  - /method@methods.potential_diffusion: potential_diffusion
  - /method@methods.ddpm_guided: ddpm_guided
  - /method@methods.ddpm_set_best_x8: ddpm_set_best_x8
  - /method@methods.settle_mse_set_comp: settle_mse_set_comp
  - /method@methods.settle_mdn_set_comp_x4: settle_mdn_set_comp_x4
  - /method@methods.settle_mdn_set_comp_x4_conv: settle_mdn_set_comp_x4_conv
  - /method@methods.settle_mdn_set_comp_conv: settle_mdn_set_comp_conv
  - /method@methods.settle_mse_set_comp_conv: settle_mse_set_comp_conv
  - /method@methods.settle_mdn_set_comp_x8: settle_mdn_set_comp_x8
  - /method@methods.settle_mdn_set_comp_x16: settle_mdn_set_comp_x16
  - /method@methods.settle_ddpm_set_comp_x4: settle_ddpm_set_comp_x4
  - /method@methods.settle_mdn_set_analytic_x8: settle_mdn_set_analytic_x8
  - /method@methods.settle_mse_set_analytic: settle_mse_set_analytic
  - _self_

name: slalom
runner: settling.experiments.slalom
# Every learned model here reads the obstacles through the same set encoder (a fair comparison, and
# defined for any K): the baselines, then Settling on the compositional critic (single start, the paper's
# form, and multi-start), then the same starts on the analytic energy (the ceiling).
# experiment=slalom_full adds the flat-MLP versions of the baselines and of Settling.
run: [mse_set, mdn_set_best, mdn_set_sample, ddpm_set, ddpm_set_best_x8, ddpm_guided, potential_diffusion, flow_set,
      ibc_set, settle_mse_set_comp_conv, settle_mdn_set_comp_conv, settle_mdn_set_comp_x16, settle_mse_set_analytic,
      settle_mdn_set_analytic_x8]
models:          # each model's sizes (configs/model/) and training (settling.learning.loop.TrainerConfig)
  mse: {model: {hidden: 128, depth: 3}, trainer: {steps: 5000}}
  mse_set: {model: {hidden: 128, depth: 3, encoder: set}, trainer: {steps: 5000}}
  critic:
    model: {hidden: 256, depth: 3}
    trainer: {steps: 15000}
    mining: {method: settle_mse_critic, every: 500, contexts: 2048, slot: random}
  comp_critic:   # the margin loss, negatives mined where the 4-start converged runs end, no denoising term (chosen
                 # on validation seeds over 9 critic configs, t0-t4 and c1-c5 of docs/slalom.md: c4)
    model: {dsm_weight: 0.0}
    trainer: {steps: 4000, batch_size: 128}
    mining: {method: settle_mdn_set_comp_x4_conv, every: 500, contexts: 256, slot: random}
  mdn: {model: {components: 8, hidden: 128, depth: 3}, trainer: {steps: 8000}}
  mdn_set: {model: {components: 8, hidden: 128, depth: 3, encoder: set}, trainer: {steps: 8000}}  # Settling's starts
  # The baselines' own MDNs, each its rows' winner of 5 trials on validation seeds (docs/slalom.md):
  mdn_best_set: {model: {components: 16, hidden: 128, depth: 3, encoder: set}, trainer: {steps: 8000}}
  mdn_sample_set: {model: {components: 8, hidden: 256, depth: 3, encoder: set}, trainer: {steps: 8000}}
  ddpm: {model: {diffusion_steps: 200, hidden: 256, depth: 3}, trainer: {steps: 15000}}
  ddpm_set: {model: {diffusion_steps: 200, hidden: 512, depth: 3, encoder: set}, trainer: {steps: 60000}}  # 5 trials
  ibc: {model: {near_fraction: 0.25}, trainer: {steps: 2000, batch_size: 128}}
  ibc_set: {model: {near_fraction: 0.25, encoder: set}, trainer: {steps: 2000, batch_size: 128}}
  # IBC's released recipes: 8 counter-examples, all made by 100 steps of its Langevin, with its gradient
  # penalty (margin 1); and 256 uniform counter-examples for its derivative-free inference. lr 1e-3, batch 128
  # (the recipes' 512 cost 1.4 s a step for DFO and about 5 s for Langevin on a 2-core CPU). On validation
  # seeds, K = 6: Langevin 44/200 (75/200 at 4,000 steps, the winner; 18/200 with 50 Langevin steps), DFO 9/200,
  # this code's recipe (ibc_set) 1/200 (docs/slalom.md).
  ibc_langevin_set:
    model: {encoder: set, negatives: 8, langevin_fraction: 1.0, langevin_steps: 100, langevin_noise: 1.0,
            langevin: ibc, grad_margin: 1.0, box_pad: 0.05}
    trainer: {steps: 4000, batch_size: 128, lr: 1.0e-3}
  ibc_dfo_set:
    model: {encoder: set, negatives: 256, langevin_fraction: 0.0, box_pad: 0.05}
    trainer: {steps: 2000, batch_size: 128, lr: 1.0e-3}
  flow_set: {model: {hidden: 256, depth: 3, encoder: set}, trainer: {steps: 32000}}  # 5 trials
  potential_set: {trainer: {steps: 64000}}   # 5 trials; 32k -> 64k: 121 -> 130 of 200, flattening (docs/slalom.md)

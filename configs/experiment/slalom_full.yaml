# @package _global_
# The slalom experiment with the flat-MLP versions of every learned method beside the set-encoder ones:
# python eval/evaluate.py experiment=slalom_full. The flat models read a padded vector of max(train_ks)
# obstacle slots, so they are n/a at K = 8 and 10. Beside the default critic, two trials of docs/slalom.md settled
# from the same 16 starts, so the failure split of each critic is measured on the same contexts: t0 (no denoising
# term, negatives mined where 4 starts end after 100 steps) and t2, the previous default (the denoising term,
# lambda 0.3 and sigma 0.05, on the default's mining).
defaults:
  - slalom
  - /model@models.mse.model: mlp_proposal
  - /model@models.critic.model: mlp_critic
  - /model@models.mdn.model: mdn
  - /model@models.ddpm.model: ddpm
  - /model@models.ibc.model: ibc
  - /model@models.ibc_set_langevin.model: ibc
  - /model@models.ibc_set_dfo.model: ibc
  - /method@methods.predict-mse-flat: predict-mse-flat
  - /method@methods.predict-mdn-flat: predict-mdn-flat
  - /method@methods.sample-mdn-flat: sample-mdn-flat
  - /method@methods.sample-ddpm-flat: sample-ddpm-flat
  - /method@methods.sample-ibc-flat: sample-ibc-flat
  - /method@methods.settle-mse-critic-fixed-flat: settle-mse-critic-fixed-flat
  - /method@methods.settle-mdn-critic-fixed-flat: settle-mdn-critic-fixed-flat
  - /method@methods.settle-mse-analytic-fixed-flat: settle-mse-analytic-fixed-flat
  - /method@methods.sample-ibc-langevin: sample-ibc-langevin
  - /method@methods.sample-ibc-dfo: sample-ibc-dfo
  - /method@methods.settle-mse-comp-k100: settle-mse-comp-k100
  - /method@methods.settle-mdn4-comp-k100: settle-mdn4-comp-k100
  - /method@methods.settle-mdn8-comp-k100: settle-mdn8-comp-k100
  - /method@methods.settle-ddpm4-comp-k100: settle-ddpm4-comp-k100
  - /model@models.comp_critic_t0.model: comp_critic
  - /method@methods.settle-mdn16-compt0-tol: settle-mdn16-comp-tol
  - /model@models.comp_critic_t2.model: comp_critic
  - /method@methods.settle-mdn16-compt2-tol: settle-mdn16-comp-tol
  - /method@methods.settle-mdn16-comp-tol: settle-mdn16-comp-tol
  - /method@methods.settle-mdn16-comp-k12: settle-mdn16-comp-k12
  - /method@methods.settle-mdn8-analytic-fixed: settle-mdn8-analytic-fixed
  - /method@methods.settle-mdn8ddpm8-comp-tol: settle-mdn16-comp-tol
  - _self_

name: slalom_full
run: [predict-mse-flat, predict-mdn-flat, sample-mdn-flat, sample-ddpm-flat, sample-ibc-flat,
      settle-mse-critic-fixed-flat, settle-mdn-critic-fixed-flat, settle-mse-analytic-fixed-flat, predict-mse,
      predict-mdn, sample-mdn, sample-ddpm, sample-ddpm-best8, sample-flow, sample-ibc, settle-mse-comp-k100,
      settle-mdn8-comp-k100, settle-mdn16-comp-k12, settle-ddpm16-comp-k12, settle-ddpm4-comp-k100,
      settle-mdn16-comp-tol, settle-mdn16-compt0-tol, settle-mdn16-compt2-tol, settle-ddpm16-comp-tol,
      settle-mdn8ddpm8-comp-tol, settle-mse-analytic-fixed, settle-mdn8-analytic-fixed, settle-ddpm16-analytic-fixed]
models:          # the flat models' sizes and training, each its rows' winner on validation seeds (docs/slalom.md)
  mse: {model: {hidden: 128, depth: 3}, trainer: {steps: 5000}}
  critic:
    model: {hidden: 256, depth: 3}
    trainer: {steps: 15000}
    mining: {method: settle-mse-critic-fixed-flat, every: 500, contexts: 2048, slot: random}
  mdn: {model: {components: 8, hidden: 128, depth: 3}, trainer: {steps: 8000}}
  ddpm: {model: {diffusion_steps: 200, hidden: 256, depth: 3}, trainer: {steps: 15000}}
  ibc: {model: {near_fraction: 0.25}, trainer: {steps: 2000, batch_size: 128}}
  # IBC's released recipes: 8 counter-examples, all made by 100 steps of its Langevin, with its gradient
  # penalty (margin 1); and 256 uniform counter-examples for its derivative-free inference. lr 1e-3, batch 128
  # (the recipes' 512 cost 1.4 s a step for DFO and about 5 s for Langevin on a 2-core CPU). On validation
  # seeds, K = 6: Langevin 44/200 (75/200 at 4,000 steps, the winner; 18/200 with 50 Langevin steps), DFO 9/200,
  # this code's recipe (ibc_set) 1/200 (docs/slalom.md).
  ibc_set_langevin:
    model: {encoder: set, negatives: 8, langevin_fraction: 1.0, langevin_steps: 100, langevin_noise: 1.0,
            langevin: ibc, grad_margin: 1.0, box_pad: 0.05}
    trainer: {steps: 4000, batch_size: 128, lr: 1.0e-3}
  ibc_set_dfo:
    model: {encoder: set, negatives: 256, langevin_fraction: 0.0, box_pad: 0.05}
    trainer: {steps: 2000, batch_size: 128, lr: 1.0e-3}
  comp_critic_t0:      # t0: the margin loss alone, negatives mined where 4 starts x 100 steps end, every 1,000 steps
    model: {dsm_weight: 0.0}
    trainer: {steps: 4000, batch_size: 128}
    mining:
      method: {_target_: settling.methods.multistart.MultiStartSettling, proposal: mdn_set, constraint: comp_critic_t0,
               starts: 4, operator: {lr: 0.002, steps: 100, sigma: 0.0}}
      every: 1000
      contexts: 256
      slot: random
  comp_critic_t2:      # t2: the denoising term on the default's mining (the default until 2026-12-24)
    model: {dsm_weight: 0.3, dsm_sigmas: [0.05]}
    trainer: {steps: 4000, batch_size: 128}
    mining:
      method: {_target_: settling.methods.multistart.MultiStartSettling, proposal: mdn_set, constraint: comp_critic_t2,
               starts: 4, operator: {lr: 0.002, steps: 400, stop_tol: 0.01, check_every: 25, line_search: true,
                                     sigma: 0.0}}
      every: 500
      contexts: 256
      slot: random
methods:
  settle-mdn16-compt0-tol:
    label: learned Settling (16 MDN-set starts, settled to convergence + comp. critic t0, unshaped)
    constraint: comp_critic_t0
  settle-mdn16-compt2-tol:
    label: learned Settling (16 MDN-set starts, settled to convergence + comp. critic t2, denoising term)
    constraint: comp_critic_t2
  # The start sources that validation seeds compared with DDPM's (the default's): MDN's 16 (the default until
  # 2026-12-24) and a mix of the two, on the default critic and the same settling (docs/slalom.md, "Starts and
  # unseen seeds").
  settle-mdn8ddpm8-comp-tol:
    label: learned Settling (8 MDN-set + 8 DDPM-set starts, settled to convergence + comp. critic)
    proposal: [mdn_set, ddpm_set]
    starts: 8

# @package _global_
# The slalom experiment with the flat-MLP versions of every learned method beside the set-encoder ones:
# python eval/evaluate.py experiment=slalom_full. The flat models read a padded vector of max(train_ks)
# obstacle slots, so they are n/a at K = 8 and 10. Beside the default critic, two trials of docs/slalom.md settled
# from the same 16 starts, so the failure split of each critic is measured on the same contexts: t0 (no denoising
# term, negatives mined where 4 starts end after 100 steps) and t2, the previous default (the denoising term,
# lambda 0.3 and sigma 0.05, on the default's mining).
defaults:
  - slalom
  - /model@models.comp_critic_t0.model: comp_critic
  - /method@methods.settle_mdn_set_comp_t0_conv: settle_mdn_set_comp_conv
  - /model@models.comp_critic_t2.model: comp_critic
  - /method@methods.settle_mdn_set_comp_t2_conv: settle_mdn_set_comp_conv
  - _self_

name: slalom_full
run: [mse, mdn_best, mdn_sample, ddpm, ibc, settle_mse_critic, settle_mdn_critic, settle_mse_analytic,
      mse_set, mdn_set_best, mdn_set_sample, ddpm_set, ddpm_set_best_x8, flow_set, ibc_set,
      settle_mse_set_comp, settle_mdn_set_comp_x8, settle_mdn_set_comp_x16, settle_ddpm_set_comp_x4,
      settle_mdn_set_comp_conv, settle_mdn_set_comp_t0_conv, settle_mdn_set_comp_t2_conv,
      settle_mse_set_analytic, settle_mdn_set_analytic_x8]
models:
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
  settle_mdn_set_comp_t0_conv:
    label: learned Settling (16 MDN-set starts, settled to convergence + comp. critic t0, unshaped)
    constraint: comp_critic_t0
  settle_mdn_set_comp_t2_conv:
    label: learned Settling (16 MDN-set starts, settled to convergence + comp. critic t2, denoising term)
    constraint: comp_critic_t2

# @package _global_
# The slalom experiment with the flat-MLP versions of every learned method beside the set-encoder ones:
# python eval/evaluate.py experiment=slalom_full. The flat models read a padded vector of max(train_ks)
# obstacle slots, so they are n/a at K = 8 and 10.
defaults:
  - slalom

name: slalom_full
run: [mse, mdn_best, mdn_sample, ddpm, ibc, settle_mse_critic, settle_mdn_critic, settle_mse_analytic,
      mse_set, mdn_set_best, mdn_set_sample, ddpm_set, ddpm_set_best_x8, flow_set, ibc_set,
      settle_mse_set_comp, settle_mdn_set_comp_x8, settle_mdn_set_comp_x16, settle_ddpm_set_comp_x4,
      settle_mse_set_analytic, settle_mdn_set_analytic_x8]

# @package _global_
# The Panda experiment with the rows left out of the default run for time beside the default rows:
# python eval/evaluate.py experiment=panda_full.
# - settle_ddpm_critic_x16: learned Settling from 16 DDPM starts (DDPM samples as Settling's starts);
# - settle_mdn_analytic_x4: MDN starts in rounds settled on the analytic energy, picked by the sphere model's verdict,
#   the ceiling of Settling when the constraint is known;
# - settle_mdn_critic_x4 and settle_mdn_nearest_critic: the earlier rows whose extra rounds of starts are triggered
#   by the sphere model's verdict (a geometric test: departures from the strict rule, labelled so in docs/panda.md);
#   their strict column is still the lowest critic energy among every start they settled;
# - settle_nearest_critic_x4: the nearest training demonstrations as the starts (the retrieval trial of docs/panda.md).
defaults:
  - panda
  - /method/panda@methods.settle_mdn_critic_x4: settle_mdn_critic_x4
  - /method/panda@methods.settle_mdn_analytic_x4: settle_mdn_analytic_x4
  - /method/panda@methods.settle_mdn_nearest_critic: settle_mdn_nearest_critic
  - /method/panda@methods.settle_nearest_critic_x4: settle_nearest_critic_x4
  - /method/panda@methods.settle_ddpm_critic_x16: settle_ddpm_critic_x16
  - _self_

name: panda_full
run: [straight, mse_set, mdn_set_best, mdn_set_sample, ddpm_set, ddpm_guided, flow_set, ibc_set, settle_mse_critic,
      settle_mdn_critic_x16, settle_ddpm_critic_x16, settle_straight_analytic, settle_mse_analytic,
      settle_mdn_critic_x4, settle_mdn_analytic_x4, settle_mdn_nearest_critic]

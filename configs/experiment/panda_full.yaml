# @package _global_
# The Panda experiment with the analytic energy's multi-start row beside the default rows:
# python eval/evaluate.py experiment=panda_full. That row (MDN starts in rounds settled on the analytic energy,
# picked as the critic's are) is the ceiling of learned Settling when the constraint is known; it is left out of
# the default run for time (about 11 minutes of a cold run on 2 cores).
defaults:
  - panda

name: panda_full
run: [straight, mse_set, mdn_set_best, mdn_set_sample, ddpm_set, flow_set, ibc_set, settle_mse_critic, settle_mdn_critic_x4,
      settle_straight_analytic, settle_mse_analytic, settle_mdn_analytic_x4]

# @package _global_
# The Panda experiment with two rows left out of the default run for time beside the default rows:
# python eval/evaluate.py experiment=panda_full.
# - settle_mdn_analytic_x4: MDN starts in rounds settled on the analytic energy, picked as the critic's are, the
#   ceiling of learned Settling when the constraint is known (about 11 minutes of a cold run on 2 cores);
# - settle_mdn_nearest_critic: MDN starts and the nearest training demonstrations, settled on the critic (about
#   11 minutes; validation did not choose it over settle_mdn_critic_x4, docs/panda.md).
defaults:
  - panda

name: panda_full
run: [straight, mse_set, mdn_set_best, mdn_set_sample, ddpm_set, flow_set, ibc_set, settle_mse_critic, settle_mdn_critic_x4,
      settle_straight_analytic, settle_mse_analytic, settle_mdn_analytic_x4, settle_mdn_nearest_critic]

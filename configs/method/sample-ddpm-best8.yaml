# DDPM's best-of-N: 8 draws of the set-encoder DDPM at 50 steps, the lowest compositional-critic
# energy kept (zero settling steps: selection only).
_target_: settling.methods.multistart.MultiStartSettling
label: DDPM (set), best of 8 by the comp. critic
proposal: ddpm_set
trials: 5              # the DDPM's (sample-ddpm.yaml)
constraint: comp_critic
starts: 8
sample_steps: 50
operator:
  sigma: 0.0
  steps: 0

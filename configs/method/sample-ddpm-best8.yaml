# DDPM's best-of-N: 8 draws of the set-encoder DDPM at 50 steps, the one the compositional critic ranks first
# (`select`: the lowest energy by default; experiment=slalom sets its largest pair term; zero settling steps).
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

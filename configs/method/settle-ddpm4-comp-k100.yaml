# Multi-start learned Settling from 4 draws of the set-encoder DDPM at 10 denoising steps, each
# settled on the compositional critic, the lowest critic energy kept.
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (4 DDPM-set starts @10 + comp. critic)
proposal: ddpm_set
constraint: comp_critic
starts: 4
sample_steps: 10
operator:
  lr: 0.002
  steps: 100
  sigma: 0.0

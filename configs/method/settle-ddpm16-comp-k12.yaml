# Multi-start learned Settling, short, from DDPM's starts: 16 draws of the set-encoder DDPM (its whole 200-step
# chain each), 12 settling steps each on the compositional critic, the start its `select` ranks first kept (as the
# converged row). The converged row's starts (settle-ddpm16-comp-tol) with the short row's 12 steps
# (settle-mdn16-comp-k12, chosen on the compute sweep at K = 6). It draws the converged row's stream: the same 16
# starts, sampled once.
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (16 DDPM-set starts x 12 steps + comp. critic)
proposal: ddpm_set
constraint: comp_critic
trials: 10             # the critic's: 10 configs on validation seeds (t0-t4, then c1, c2, c4-c6; docs/slalom.md)
starts: 16
stream: settle-ddpm16-comp-tol   # the same starts as the converged learned row
operator:
  lr: 0.002
  steps: 12
  sigma: 0.0

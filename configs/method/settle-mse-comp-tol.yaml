# Single-start learned Settling, the paper's form, settled to convergence: the set-encoder MSE proposal, a
# one-time tie-break, descent on the compositional critic until |grad E| < stop_tol (at most 2000 steps).
_target_: settling.methods.settling.Settling
label: learned Settling, single start (MSE set + comp. critic, to convergence)
proposal: mse_set
constraint: comp_critic
trials: 10             # the critic's: 10 configs on validation seeds (t0-t4, then c1, c2, c4-c6; docs/slalom.md)
operator:
  lr: 0.002
  steps: 2000
  stop_tol: 0.01
  check_every: 25
  line_search: true       # backtracking: the step halves until the energy falls (Armijo)

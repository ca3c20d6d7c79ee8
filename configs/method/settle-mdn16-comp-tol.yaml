# Multi-start learned Settling settled to convergence: 16 draws of the set-encoder MDN, each relaxed on the
# compositional critic until its gradient norm is below stop_tol (checked every 25 steps, at most 2000
# steps), the lowest critic energy kept (no validity oracle).
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (16 MDN-set starts, settled to convergence + comp. critic)
proposal: mdn_set
constraint: comp_critic
trials: 10             # the critic's: 10 configs on validation seeds (t0-t4, then c1, c2, c4-c6; docs/slalom.md)
starts: 16
operator:
  lr: 0.002
  steps: 2000            # the cap
  stop_tol: 0.01         # stop once |grad E| < 0.01 (the step is then below lr x 0.01 = 2e-5)
  check_every: 25
  line_search: true       # backtracking: the step halves until the energy falls (Armijo)
  sigma: 0.0

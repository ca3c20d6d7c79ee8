# Multi-start learned Settling settled to convergence, from DDPM's starts: 16 draws of the set-encoder DDPM
# (each its whole 200-step chain), each relaxed on the compositional critic until its gradient norm is below
# stop_tol (checked every 25 steps, at most 2000 steps), the start its `select` ranks first kept (the lowest critic
# energy by default; experiment=slalom sets the critic's largest pair term), no validity oracle. The
# start source was chosen on validation seeds over 16 MDN draws and 8 MDN + 8 DDPM draws, by the largest sum of
# valid contexts over K = 6, 8 and 10 (docs/slalom.md, "Starts and unseen seeds"); every other setting is the MDN
# row's.
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (16 DDPM-set starts, settled to convergence + comp. critic)
proposal: ddpm_set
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

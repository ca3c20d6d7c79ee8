# Multi-start learned Settling to convergence with 4 MDN-set starts (a critic's mining method: its negatives
# come from where long runs on the current critic end).
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (4 MDN-set starts, to convergence + comp. critic)
proposal: mdn_set
constraint: comp_critic
starts: 4
operator:
  lr: 0.002
  steps: 400
  stop_tol: 0.01
  check_every: 25
  line_search: true       # backtracking: the step halves until the energy falls (Armijo)
  sigma: 0.0

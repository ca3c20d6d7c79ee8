# The constraint known, from the learned row's starts: 16 draws of the set-encoder DDPM (its whole 200-step chain
# each) settled on the analytic energy, the lowest analytic energy kept. It draws the learned row's stream, so its
# 16 starts are that row's (the same draws, sampled once: settling.methods.multistart.DrawCache).
_target_: settling.methods.multistart.MultiStartSettling
label: analytic Settling (16 DDPM-set starts + analytic energy)
proposal: ddpm_set
constraint: analytic
trials: 1              # the proposal's defaults; the energy is known
starts: 16
stream: settle-ddpm16-comp-tol   # the same starts as the converged learned row
operator:
  sigma: 0.0

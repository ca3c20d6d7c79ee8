# A CHOMP-like baseline: the straight line settled on the analytic energy (sphere model, smoothness, limits).
_target_: settling.methods.settling.Settling
label: analytic Settling from the straight line (CHOMP-like)
proposal: straight
constraint: analytic
trials: 0              # the energy is known

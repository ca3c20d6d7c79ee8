# The ceiling when the constraint is known: the same 8 MDN-set starts settled on the analytic
# energy, the lowest analytic energy kept.
_target_: settling.methods.multistart.MultiStartSettling
label: analytic Settling (8 MDN-set starts + analytic energy)
proposal: mdn_set
constraint: analytic
trials: 1              # the proposal's defaults; the energy is known
starts: 8
operator:
  sigma: 0.0

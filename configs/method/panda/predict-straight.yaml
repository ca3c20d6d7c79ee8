# The straight joint-space line from start to goal, as it is (no network, no energy, no tie-break).
_target_: settling.methods.settling.Settling
label: straight line
proposal: straight
constraint: null
trials: 0
operator:
  sigma: 0.0

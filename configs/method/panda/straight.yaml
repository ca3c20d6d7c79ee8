# The straight joint-space line from start to goal, as it is (no network, no energy).
_target_: settling.methods.settling.Settling
label: straight line
proposal: straight
constraint: null
trials: 0

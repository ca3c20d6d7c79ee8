# The ceiling when the constraint is known: the same 4 MDN starts settled on the analytic energy.
_target_: settling.methods.settling.MultiStartSettling
label: analytic Settling (4 MDN starts + analytic energy)
proposal: mdn_set
constraint: analytic
trials: 1
starts: 4

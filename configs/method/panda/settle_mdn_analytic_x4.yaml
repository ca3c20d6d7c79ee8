# The ceiling when the constraint is known: the same 4 MDN starts settled on the analytic energy, picked as the
# critic's are (the lowest energy among the starts its own sphere model predicts free).
_target_: settling.methods.multistart.MultiStartSettling
label: analytic Settling (4 MDN starts + analytic energy)
proposal: mdn_set
constraint: analytic
verdict: sphere_model  # which settled starts may be picked: the sphere model's verdict (validation, docs/panda.md)
trials: 1
starts: 4
rounds: 1              # up to this many rounds of `starts`, more only where the verdict calls none free

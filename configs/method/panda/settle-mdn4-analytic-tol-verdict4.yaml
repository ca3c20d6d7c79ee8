# The ceiling when the constraint is known: MDN starts settled on the analytic energy, in rounds and picked as the
# critic's are (the lowest energy among the starts its own sphere model predicts free).
_target_: settling.methods.multistart.MultiStartSettling
label: analytic Settling (4 MDN starts x up to 4 rounds + analytic energy)
proposal: mdn_set
constraint: analytic
verdict: sphere_model  # which settled starts may be picked: the sphere model's verdict (validation, docs/panda.md)
trials: 1
starts: 4
rounds: 4              # up to 4 rounds of `starts`, more only where the verdict calls none free (validation)
sample_temperature: 0.5  # the MDN's draws at half its scale (trials 0 / 0.5 / 1 on validation, docs/panda.md)

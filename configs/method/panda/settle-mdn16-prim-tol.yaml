# The headline row until the start-mix trial (docs/panda.md); now in experiment=panda_full. Learned Settling,
# multi-start: 16 MDN draws (at half the MDN's scale, chosen on validation) settled on the compositional critic in
# one round; the pick by the experiment's learned rule (strict: no geometric test of any kind). The experiment's selection phase reports the same 16 candidates picked by the sphere model's verdict
# as `success_verified`, as it does for every method.
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (16 MDN starts + critic)
proposal: mdn_set
constraint: prim_critic
trials: 12             # critic configs tried on the validation split (docs/panda.md)
starts: 16
rounds: 1
sample_temperature: 0.5  # the MDN's draws at half its scale (trials 0 / 0.5 / 1 on validation, docs/panda.md)

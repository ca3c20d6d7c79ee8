# Learned Settling, multi-start: 4 MDN draws settled on the compositional critic; of the starts the sphere model
# predicts free (the geometry the critic reads), the lowest critic energy is kept, the lowest of all where it
# predicts none free (no checker: the judge's meshes are not used).
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (4 MDN starts + critic)
proposal: mdn_set
constraint: prim_critic
verdict: sphere_model  # which settled starts may be picked: the sphere model's verdict (validation, docs/panda.md)
trials: 11             # critic configs tried on the validation split (docs/panda.md)
starts: 4
rounds: 1              # up to this many rounds of `starts`, more only where the verdict calls none free

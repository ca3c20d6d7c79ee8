# Not in the default run (4 times the 4-start row's time): run=[settle_mdn_critic_x16].
# Learned Settling, multi-start: 16 MDN draws settled on the compositional critic; of the starts the sphere model
# predicts free (the geometry the critic reads), the lowest critic energy is kept, the lowest of all where it
# predicts none free (no checker: the judge's meshes are not used).
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (16 MDN starts + critic)
proposal: mdn_set
constraint: prim_critic
verdict: sphere_model  # which settled starts may be picked: the sphere model's verdict (validation, docs/panda.md)
trials: 11             # critic configs tried on the validation split (docs/panda.md)
starts: 16
rounds: 1              # up to this many rounds of `starts`, more only where the verdict calls none free

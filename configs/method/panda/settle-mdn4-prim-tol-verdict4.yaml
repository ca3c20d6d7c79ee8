# Learned Settling, multi-start: 4 MDN draws settled on the compositional critic, and 4 more, up to 16, for the
# problems where the sphere model (the geometry the critic reads) predicts none of the starts so far free; of every
# start settled, the lowest critic energy among those it predicts free is kept, the lowest of all where it predicts
# none free (no checker: the judge's meshes are not used).
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (4 MDN starts x up to 4 rounds + critic)
proposal: mdn_set
constraint: prim_critic
verdict: sphere_model  # which settled starts may be picked: the sphere model's verdict (validation, docs/panda.md)
trials: 12             # critic configs tried on the validation split (docs/panda.md)
starts: 4
rounds: 4              # up to 4 rounds of `starts`, more only where the verdict calls none free (validation)
sample_temperature: 0.5  # the MDN's draws at half its scale (trials 0 / 0.5 / 1 on validation, docs/panda.md)

# Not in the default run (about twice the 4-start row's time): run=[settle_mdn_critic_r4].
# Learned Settling, multi-start in rounds: 4 MDN draws settled on the compositional critic, and 4 more, up to 16,
# for the problems where the sphere model predicts none of the starts so far free; of every start settled, the
# lowest critic energy among those it predicts free is kept, the lowest of all where it predicts none free.
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (4 MDN starts x up to 4 rounds + critic)
proposal: mdn_set
constraint: prim_critic
verdict: sphere_model  # which settled starts may be picked, and where more are drawn: the sphere model's verdict
trials: 11             # critic configs tried on the validation split (docs/panda.md)
starts: 4
rounds: 4              # up to this many rounds of `starts`, more only where the verdict calls none free

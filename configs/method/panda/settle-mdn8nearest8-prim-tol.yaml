# The headline row (the start-mix trial of docs/panda.md, chosen on validation). Learned Settling from two start
# sources in one round: 8 MDN draws and the 8 nearest training demonstrations (by start and goal, in the problem's
# family) per problem, 16 starts in all, settled on the compositional critic; the pick by the experiment's learned
# rule (strict: no geometric test of any kind).
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (8 MDN + 8 nearest-demonstration starts + critic)
proposal: [mdn_set, nearest]   # each draws `starts` per problem
constraint: prim_critic
trials: 1              # the start-mix trial on the validation split (docs/panda.md)
starts: 8
rounds: 1
sample_temperature: 0.5  # the MDN's, as the 16 MDN starts' row (the nearest demonstrations take none)

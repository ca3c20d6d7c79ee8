# Learned Settling, multi-start from two samplers: in every round 2 MDN draws and the next 2 nearest training
# demonstrations (by start and goal, in the problem's family) per problem, settled on the compositional critic, up
# to 4 rounds where the sphere model predicts none of the starts so far free; the pick as in
# settle-mdn4-prim-tol-verdict4 (no checker). 4 starts a round, as that row.
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (2 MDN + 2 nearest-demonstration starts x up to 4 rounds + critic)
proposal: [mdn_set, nearest]   # each draws `starts` per problem in every round
constraint: prim_critic
verdict: sphere_model
trials: 2              # 2 + 2 and 4 + 4 starts a round, on the validation split (docs/panda.md)
starts: 2
rounds: 4
sample_temperature: 0.5  # the MDN's, as settle-mdn4-prim-tol-verdict4 (the nearest demonstrations take none)

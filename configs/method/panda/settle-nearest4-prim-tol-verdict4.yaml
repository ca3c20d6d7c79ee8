# Learned Settling from the nearest training demonstrations alone: the 4 nearest (by start and goal, in the
# problem's family) per problem, and the next 4, up to 16, where the sphere model predicts none free; settled on the
# compositional critic, the pick as in settle-mdn4-prim-tol-verdict4 (no checker).
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (4 nearest-demonstration starts x up to 4 rounds + critic)
proposal: nearest
constraint: prim_critic
verdict: sphere_model
trials: 1
starts: 4
rounds: 4

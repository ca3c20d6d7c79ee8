# The retrieval trial as a method: the 4 training demonstrations nearest to each problem (by start and goal, in
# its family; the task's `nearest` sampler) as the starts, settled on the analytic energy with no tie-break, one kept
# by the sphere model's verdict (a geometric test: a departure from the strict rule). Its any-of-4 column is the
# retrieval's reach. experiment=panda_full split=validation "run=[settle-nearest4-analytic-tol-verdict1]"
_target_: settling.methods.multistart.MultiStartSettling
label: analytic Settling (4 nearest-demonstration starts + analytic energy, the verdict picks)
proposal: nearest
constraint: analytic
verdict: sphere_model
trials: 1
starts: 4
rounds: 1
operator:
  sigma: 0.0

# The MSE proposal with a set encoder over the obstacles, on its own (one network evaluation).
_target_: settling.methods.samplers.ProposalOnly
label: MSE proposal alone (set)
model: mse_set
trials: 5              # the default won (every trial 0/200 valid)

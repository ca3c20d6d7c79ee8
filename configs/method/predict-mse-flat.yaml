# The MSE proposal on its own: the mean-seeking point estimate (one network evaluation).
_target_: settling.methods.samplers.ProposalOnly
label: MSE proposal alone
model: mse

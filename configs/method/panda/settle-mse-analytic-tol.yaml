# Analytic Settling from the MSE proposal.
_target_: settling.methods.settling.Settling
label: analytic Settling (MSE + analytic energy)
proposal: mse_set
constraint: analytic
trials: 1

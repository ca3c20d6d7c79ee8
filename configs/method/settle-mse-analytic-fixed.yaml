# Single-start analytic Settling from the set-encoder MSE proposal (the constraint is known).
_target_: settling.methods.settling.Settling
label: analytic Settling (MSE set + analytic energy)
proposal: mse_set
constraint: analytic
trials: 1              # the proposal's defaults; the energy is known

# Settling the MSE proposal on the task's analytic energy (the constraint is known).
_target_: settling.methods.settling.Settling
label: analytic Settling (MSE + analytic energy)
proposal: mse
constraint: analytic

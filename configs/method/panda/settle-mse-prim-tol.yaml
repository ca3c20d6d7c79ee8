# Learned Settling, single start: the MSE proposal settled on the compositional critic.
_target_: settling.methods.settling.Settling
label: learned Settling (MSE + critic)
proposal: mse_set
constraint: prim_critic
trials: 12             # critic configs tried on the validation split (docs/panda.md)

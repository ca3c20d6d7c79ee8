# Learned Settling: the MSE proposal, a one-time tie-break, descent on the margin critic.
_target_: settling.methods.settling.Settling
label: learned Settling (MSE + critic)
proposal: mse
constraint: critic
operator:
  lr: 0.03               # the critic's gradients are about 10x smaller than the analytic energy's

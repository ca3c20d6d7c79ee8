# Single-start learned Settling, the paper's form: the set-encoder MSE proposal, a one-time tie-break,
# descent on the compositional critic.
_target_: settling.methods.settling.Settling
label: learned Settling (MSE set + comp. critic)
proposal: mse_set
constraint: comp_critic
operator:
  lr: 0.002
  steps: 100

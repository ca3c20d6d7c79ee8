# An MLP energy critic E(s, c) trained with the margin loss (settling.models.critic.MLPCritic).
_target_: settling.models.critic.MLPCritic
hidden: 128            # width of each hidden layer
depth: 3               # number of hidden layers
activation: silu       # smooth: the operator descends its gradient
margin: 1.0            # the hinge max(0, E(s+) - E(s-) + margin)
energy_reg: 0.01       # + energy_reg * mean(E+^2 + E-^2)
grad_reg: 0.1          # + grad_reg * mean |grad E(s+)|^2
dsm_weight: 0.0       # + dsm_weight * denoising score matching around the positives (0: off)
dsm_sigmas: [0.05]    # its noise scales (each positive gets one, in turn)

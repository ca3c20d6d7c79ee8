# A compositional critic: one obstacle potential summed over the obstacles, plus a path-quality term
# (settling.models.critic.CompositionalCritic); reads circular obstacles, any number of them.
_target_: settling.models.critic.CompositionalCritic
hidden: 32             # width of each hidden layer
depth: 2               # number of hidden layers
activation: silu       # silu, softplus, tanh or gelu
reach: 0.1             # an obstacle acts on waypoints within this edge distance
scale: 0.05
quality_hidden: 32
max_radius: 0.15
margin: 1.0
energy_reg: 0.01
grad_reg: 0.0
dsm_weight: 0.0       # + dsm_weight * denoising score matching around the positives (0: off)
dsm_sigmas: [0.05]    # its noise scales (each positive gets one, in turn)
# dsm_obstacles (not set here: all): the denoising term on the sum over the obstacles (all), or on one obstacle
# drawn per positive (one); set it with +models.<name>.model.dsm_obstacles=one

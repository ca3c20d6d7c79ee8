# Potential-based diffusion (settling.models.potential.PotentialDiffusion): a DDPM whose noise prediction is
# the gradient of a sum of one potential per obstacle (plus an obstacle-free prior), so it composes to any K.
_target_: settling.models.potential.PotentialDiffusion
diffusion_steps: 200   # the chain's length; sampling may respace it to fewer (the method's steps)
hidden: 128            # width of each hidden layer of the per-obstacle potential
depth: 3               # number of hidden layers (both potentials)
prior_hidden: 128      # width of the obstacle-free prior's hidden layers
activation: silu       # smooth: its gradient is the noise prediction

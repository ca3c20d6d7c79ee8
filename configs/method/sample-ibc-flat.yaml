# Implicit BC: uniform samples refined by Langevin on the learned energy, the lowest kept.
_target_: settling.methods.samplers.IBCSample
label: IBC
model: ibc
inference: langevin      # 'langevin' or 'dfo' (derivative-free iterative resampling)
samples: 32
langevin_steps: 30
step_size: 0.01
noise: 0.1
dfo_iters: 3

# Implicit BC with a set encoder: uniform samples refined by Langevin on the learned energy, the lowest kept.
_target_: settling.methods.samplers.IBCSample
label: IBC (set)
model: ibc_set
trials: 5              # IBC's five configs: three recipes, two more of the Langevin one (docs/slalom.md)
inference: langevin
samples: 32
langevin_steps: 30
step_size: 0.01
noise: 0.1
dfo_iters: 3

# Ancestral sampling of potential-based diffusion (one energy gradient per denoising step), 50 of 200 steps.
_target_: settling.methods.samplers.Sample
label: potential-based diffusion (per-obstacle potentials)
model: potential_set
trials: 1              # defaults only: the other trials did not finish
steps: 50              # denoising steps (null: the whole chain)

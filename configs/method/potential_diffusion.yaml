# Ancestral sampling of potential-based diffusion (one energy gradient per denoising step), 50 of 200 steps.
_target_: settling.methods.samplers.Sample
label: potential-based diffusion (per-obstacle potentials)
model: potential_set
trials: 4              # 8k (the first default), 16k and 32k training steps, 256 wide: 32k won (docs/slalom.md)
steps: 50              # denoising steps (null: the whole chain)

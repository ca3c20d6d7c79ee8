# Ancestral sampling of potential-based diffusion (one energy gradient per denoising step), 50 of 200 steps.
_target_: settling.methods.samplers.Sample
label: potential-based diffusion (per-obstacle potentials)
model: potential_set
trials: 5              # 8k (the first default), 16k, 32k and 64k training steps, 256 wide: 64k won (docs/slalom.md)
steps: 50              # denoising steps (null: the whole chain)

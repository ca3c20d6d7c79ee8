# Ancestral sampling of the conditional DDPM at 50 denoising steps (respaced from its diffusion steps).
_target_: settling.methods.samplers.Sample
label: DDPM
model: ddpm
steps: 50              # denoising steps (null: the whole chain)

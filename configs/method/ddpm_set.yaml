# Ancestral sampling of the set-encoder DDPM at 50 denoising steps (respaced from its 200).
_target_: settling.methods.samplers.Sample
label: DDPM (set)
model: ddpm_set
steps: 50              # denoising steps (null: the whole chain)

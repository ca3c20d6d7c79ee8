# Ancestral sampling of the set-encoder DDPM at 50 denoising steps (respaced from its 200).
_target_: settling.methods.samplers.Sample
label: DDPM (set)
model: ddpm_set
trials: 3              # default, 30k training steps, 512 wide: 512 wide won (512 + 30k/60k steps did not finish)
steps: 50              # denoising steps (null: the whole chain)

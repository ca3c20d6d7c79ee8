# Ancestral sampling of the set-encoder DDPM at 50 denoising steps (respaced from its 200).
_target_: settling.methods.samplers.Sample
label: DDPM (set)
model: ddpm_set
trials: 5              # 256 wide 15k and 30k steps; 512 wide 15k, 30k, 60k steps: 512 wide 60k won (docs/slalom.md)
steps: 50              # denoising steps (null: the whole chain)

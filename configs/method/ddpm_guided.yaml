# Motion Planning Diffusion's cost guidance on the set-encoder DDPM: 50 denoising steps, the last 5
# guided down the compositional critic's gradient (-guide_scale * beta_t * grad E).
_target_: settling.methods.samplers.GuidedSample
label: DDPM (set), guided by the comp. critic
model: ddpm_set
constraint: comp_critic
steps: 50              # denoising steps (respaced from the model's diffusion steps)
guide_scale: 1.0       # the guidance weight lambda
guide_last: 5          # guide this many of the last denoising steps

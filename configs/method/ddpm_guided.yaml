# Motion Planning Diffusion's cost guidance on the set-encoder DDPM: 50 denoising steps, the last 5
# guided down the compositional critic's gradient (-guide_scale * beta_t * grad E).
_target_: settling.methods.samplers.GuidedSample
label: DDPM (set), guided by the comp. critic
model: ddpm_set
trials: 5
constraint: comp_critic
steps: 50              # denoising steps (respaced from the model's diffusion steps)
guide_scale: 10.0      # the guidance weight lambda: the winner of 5 (0.3, 1, 3, 10; last 5 or 10)
guide_last: 5          # guide this many of the last denoising steps

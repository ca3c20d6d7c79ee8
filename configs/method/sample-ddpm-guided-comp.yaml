# Motion Planning Diffusion's cost guidance on the set-encoder DDPM: 50 denoising steps, the last 5
# guided down the compositional critic's gradient (-guide_scale * beta_t * grad E).
_target_: settling.methods.samplers.GuidedSample
label: DDPM (set), guided by the comp. critic
model: ddpm_set
trials: 6              # the 5 configs below, rerun on the 60k-step DDPM, and a sixth (10, last 10): it won
constraint: comp_critic
steps: 50              # denoising steps (respaced from the model's diffusion steps)
guide_scale: 10.0      # the guidance weight lambda (0.3, 1, 3, 10 with the last 5 steps; 1 and 10 with the last 10)
guide_last: 10         # guide this many of the last denoising steps

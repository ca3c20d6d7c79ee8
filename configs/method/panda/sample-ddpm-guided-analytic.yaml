# Motion Planning Diffusion's recipe (Carvalho et al.): the set-encoder DDPM at 50 denoising steps, the last 10
# guided down the analytic collision, smoothness and limits energy (-guide_scale * beta_t * grad E). Each draw is one
# candidate; the experiment's selection phase takes the best of N by the critic (strict), as for every sampler.
_target_: settling.methods.samplers.GuidedSample
label: DDPM (set), cost-guided by the analytic energy (MPD)
model: ddpm_set
constraint: analytic
trials: 1              # the slalom winner's schedule (last 10 steps), scale for this energy's units
steps: 50
guide_scale: 0.001     # the analytic energy's collision weight is 1000 per squared metre: 1e-3 puts its gradient on the DDPM's scale
guide_last: 10

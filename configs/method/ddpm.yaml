# Ancestral sampling of the conditional DDPM (its denoising steps are the model's diffusion_steps).
_target_: settling.methods.samplers.DDPMSample
label: DDPM
model: ddpm

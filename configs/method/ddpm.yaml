# Ancestral sampling of the conditional DDPM at 50 denoising steps (respaced from its 200).
_target_: settling.methods.samplers.DDPMSample
label: DDPM
model: ddpm
steps: 50

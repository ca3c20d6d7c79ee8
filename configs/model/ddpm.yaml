# A conditional DDPM over the state's free coordinates (settling.models.ddpm.DDPM).
_target_: settling.models.ddpm.DDPM
diffusion_steps: 50    # the chain's length; sampling may respace it to fewer (the method's steps)
hidden: 128
depth: 3
activation: silu
encoder: flat
encoder_width: 64

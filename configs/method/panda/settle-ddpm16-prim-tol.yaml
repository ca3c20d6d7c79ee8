# Learned Settling from DDPM starts: 16 draws of the set-encoder DDPM (50 denoising steps, as the DDPM's own row)
# settled on the compositional critic in one round, the lowest critic energy kept (strict, as the MDN row).
_target_: settling.methods.multistart.MultiStartSettling
label: learned Settling (16 DDPM starts + critic)
proposal: ddpm_set
constraint: prim_critic
trials: 1              # the DDPM's and the critic's adopted configs, not tuned together
starts: 16
rounds: 1
sample_steps: 50

# IBC with the released recipe's Langevin inference (google-research/ibc particle configs): 512 uniform
# candidates, 100 Langevin steps (polynomial step 1e-1 -> 1e-5, step clip, unit noise), the lowest energy kept.
_target_: settling.methods.samplers.IBCSample
label: IBC (set), released Langevin recipe
model: ibc_set_langevin
trials: 5              # IBC's five configs: three recipes, two more of the Langevin one (docs/slalom.md)
inference: langevin
samples: 512
langevin_steps: 100
noise: 1.0

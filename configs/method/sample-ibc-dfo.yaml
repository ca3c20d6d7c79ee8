# IBC with the released recipe's derivative-free inference: 16,384 uniform candidates, 3 rounds of
# resampling by energy plus shrinking noise (0.33, halved each round), the lowest energy kept.
_target_: settling.methods.samplers.IBCSample
label: IBC (set), released DFO recipe
model: ibc_set_dfo
trials: 5              # IBC's five configs: three recipes, two more of the Langevin one (docs/slalom.md)
inference: dfo
samples: 16384
dfo_iters: 3

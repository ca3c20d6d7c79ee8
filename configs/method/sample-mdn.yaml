# One draw from the set-encoder MDN.
_target_: settling.methods.samplers.Sample
label: MDN, sample (set)
model: mdn_set_w256  # 256 wide: the winner of 5 trials
trials: 5

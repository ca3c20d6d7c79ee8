# The most probable component's mean of the set-encoder MDN.
_target_: settling.methods.samplers.MDNBest
label: MDN, best component (set)
model: mdn_set_k16    # 16 components: the winner of 5 trials
trials: 5

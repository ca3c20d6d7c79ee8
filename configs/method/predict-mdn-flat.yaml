# The mean of the mixture density network's most probable component.
_target_: settling.methods.samplers.MDNBest
label: MDN, best component
model: mdn

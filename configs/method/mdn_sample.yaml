# One draw from the mixture density network.
_target_: settling.methods.samplers.MDNSample
label: MDN, sample
model: mdn

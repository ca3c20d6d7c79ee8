# One draw from the mixture density network.
_target_: settling.methods.samplers.Sample
label: MDN, sample
model: mdn

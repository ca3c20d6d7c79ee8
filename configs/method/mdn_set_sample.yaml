# One draw from the set-encoder MDN.
_target_: settling.methods.samplers.Sample
label: MDN, sample (set)
model: mdn_set

# One draw from the set-encoder MDN.
_target_: settling.methods.samplers.MDNSample
label: MDN, sample (set)
model: mdn_set

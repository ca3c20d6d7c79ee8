# The operator at the slalom settings: a stiff barrier (stable below lr ~0.006), no anchor, the tie-break
# drawn from each (method, K, draw)'s own generator.
steps: 200
lr: 0.004
sigma: 0.1
clip: 5.0
lam_anchor: 0.0
anchor_to: proposal
tie_break: generator

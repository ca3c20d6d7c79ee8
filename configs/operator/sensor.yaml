# The operator of the sensor-fusion sweep: long, fine descent from the mean; lam_anchor is the anchor to it
# (the closed forms read it); stable for lr < 2 sigma^2 / (1 + 2 lam_anchor sigma^2).
steps: 3000
lr: 1.0
sigma: 1.0e-3         # the one-time tie-break; context b's stream is default_rng(task.seed + b)
clip: null
lam_anchor: 0.0
anchor_to: proposal
tol: 1.0e-8
tie_break_offset: 0

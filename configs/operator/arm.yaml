# The operator on the planar arm: backtracking line search (the analytic barrier and a critic differ in scale by
# orders of magnitude), stopped by its tolerance or a stall, no anchor, no clip, the tie-break from each method's
# own generator.
steps: 200
lr: 0.02
sigma: 0.05
clip: null
lam_anchor: 0.0
anchor_to: proposal
tie_break: generator
line_search: true
stop_tol: 1.0e-3
stop_on_stall: true
check_every: 10

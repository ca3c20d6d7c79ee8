# The operator on the Panda: backtracking line search on every path (the energies' scales differ by orders of
# magnitude between the analytic barrier and a critic), no anchor, no clip, the tie-break from each method's own
# generator, and the stopping rule.
steps: 100
lr: 0.01
sigma: 0.02
clip: null
lam_anchor: 0.0
anchor_to: proposal
tie_break: generator
line_search: true
stop_tol: 1.0e-3
check_every: 10

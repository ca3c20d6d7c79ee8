# The operator on the Panda: backtracking line search on every path (the energies' scales differ by orders of
# magnitude between the analytic barrier and a critic) that stops a path when it stalls (the float32 critic cannot
# resolve a smaller decrease), no anchor, no clip, the tie-break from each method's own generator, and the
# stopping rule. 50 steps: about 0.3 s per problem per start on two cores for the analytic energy (4 substeps).
steps: 50
lr: 0.01
sigma: 0.02
clip: null
lam_anchor: 0.0
anchor_to: proposal
tie_break: generator
line_search: true
stop_tol: 1.0e-3
stop_on_stall: true
check_every: 10

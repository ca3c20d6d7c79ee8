# The operator of the semantic illustration's stage 2 (stage 1 is the same with no tie-break and
# semantic.stage1_steps): logit descent is slow for tiny weights (rate ~ lr p_k); lr < 2 is stable.
steps: 800
lr: 1.5
sigma: 1.0e-2         # the one-time tie-break on the stage-2 logits; row i's stream is default_rng(i + offset)
clip: null
lam_anchor: 0.0
anchor_to: proposal
tol: 1.0e-3
tie_break_offset: 0

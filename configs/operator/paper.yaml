# The settling operator at the paper's released values (settling.operator.OperatorConfig).
steps: 120
lr: 0.025
sigma: 0.30
clip: 2.0
lam_anchor: 0.05
anchor_to: init
tie_break: seeded
tie_break_offset: 30000
tie_break_where: all

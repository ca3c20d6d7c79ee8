# @package _global_
# Evidence I and IV: Table 2, the 1,200-run sweep, the ablations, every figure.
name: paper
runner:
  _target_: settling.experiments.paper.run
  _partial_: true
contexts:
  first_seed: 0
  n: 100
  jitter: 0.08

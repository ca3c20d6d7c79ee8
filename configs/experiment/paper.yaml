# @package _global_
# Evidence I and IV: Table 2, the 1,200-run sweep, the ablations, every figure.
# Schema: settling.tasks.geometric.paper.PaperConfig (python eval/evaluate.py experiment=paper --help).
defaults:
  - /schema@_global_: paper
  - /task@task: geometric
  - /operator@operator: paper
  - _self_

name: paper
_target_: settling.tasks.geometric.paper.Paper
contexts:
  first_seed: 0
  n: 100
  jitter: 0.08

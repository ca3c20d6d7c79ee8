# @package _global_
# A run's returned paths refined (segments cut into factor, settled again on the analytic energy) and judged
# before and after; a trial, so on a validation run by default (settling.tasks.panda.analyses.Refine):
#   python eval/evaluate.py experiment=panda_refine source=<run> row=<method> [factor=2 operator.steps=N ...]
defaults:
  - panda
  - override /schema@_global_: panda_refine
  - _self_

name: panda_refine
_target_: settling.tasks.panda.analyses.Refine
source: ''
split: validation

# @package _global_
# A run's row: its saved candidates picked again by the learned scores of `select`, by score_model (the critic),
# with no settling and no judge (each candidate's verdict was saved with it); a trial of a rule, so on a validation
# run by default (settling.tasks.panda.analyses.Select):
#   python eval/evaluate.py experiment=panda_select source=<run> models_dir=<its models> "select=[energy]"
defaults:
  - panda
  - override /schema@_global_: panda_select
  - _self_

name: panda_select
_target_: settling.tasks.panda.analyses.Select
source: ''
split: validation

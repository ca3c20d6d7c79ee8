# @package _global_
# The Panda's training set alone, built (or found) as experiment=panda with the same overrides builds it: the
# training originals, their perturbed copies and their demonstrations, in cached chunks (a killed build resumes).
#   python eval/evaluate.py experiment=panda_data [task.cache_dir=DIR task.data.planner.workers=N ...]
defaults:
  - panda
  - override /schema@_global_: panda_data
  - _self_

name: panda_data
_target_: settling.tasks.panda.analyses.Data

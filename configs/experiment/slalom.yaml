# @package _global_
# The many-mode slalom follow-up: python eval/evaluate.py experiment=slalom [slalom.<key>=...]
# Trains every learned method into <run>/models (or reuses slalom.models_dir), then evaluates all.
name: slalom
runner:
  _target_: settling.experiments.slalom.run
  _partial_: true

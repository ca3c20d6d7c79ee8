# @package _global_
# Theorem 1 on the robot: where two valid demonstrator plans of a test problem have an invalid mean, beside a
# run's verdicts (settling.tasks.panda.modes). Every key of experiment=panda applies, and these of its own:
#   python eval/evaluate.py experiment=panda_modes source=runs/panda/latest [row=predict-mse plans=4 ...]
defaults:
  - panda
  - override /schema@_global_: panda_modes
  - _self_

name: panda_modes
_target_: settling.tasks.panda.modes.Modes
source: ''

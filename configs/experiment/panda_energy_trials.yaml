# @package _global_
# The analytic energy's validation trials: analytic Settling from the straight line on training originals under one
# energy and operator setting (how experiment=panda's energy and step were chosen; docs/panda.md lists them):
#   python eval/evaluate.py experiment=panda_energy_trials [per_family=10 task.energy.substeps=8 operator.lr=X ...]
defaults:
  - panda
  - override /schema@_global_: panda_energy_trials
  - _self_

name: panda_energy_trials
_target_: settling.tasks.panda.analyses.EnergyTrials

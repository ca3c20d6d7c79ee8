# @package _global_
# Benchmark: the Panda's analytic energy with and without its gradient, as the settling rows call it:
#   python eval/evaluate.py experiment=panda_energy_bench [problems=140 starts=4 repeats=5 spread=0.1 ...]
defaults:
  - panda
  - override /schema@_global_: panda_energy_bench
  - _self_

name: panda_energy_bench
_target_: settling.tasks.panda.analyses.EnergyBench

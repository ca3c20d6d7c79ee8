# @package _global_
# Illustration III, measured: the pitchfork of two-sensor fusion in the separation (settling.tasks.sensor).
name: sensor_fusion
runner:
  _target_: settling.experiments.sensor_fusion.run
  _partial_: true
threads: 1          # tiny tensors: one thread is fastest
sensor:
  sigma: 1.0
  dim: 1

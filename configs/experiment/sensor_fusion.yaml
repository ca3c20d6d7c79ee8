# @package _global_
# Illustration III, measured: the pitchfork of two-sensor fusion in the separation (settling.tasks.sensor).
# Schema: settling.experiments.sensor_fusion.SensorFusionConfig.
defaults:
  - /schema@_global_: sensor_fusion
  - /task@task: sensor
  - /operator@operator: sensor
  - _self_

name: sensor_fusion
_target_: settling.experiments.sensor_fusion.run
threads: 1          # tiny tensors: one thread is fastest

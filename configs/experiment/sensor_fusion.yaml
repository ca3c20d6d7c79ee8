# @package _global_
# Illustration III, measured: the pitchfork of two-sensor fusion in the separation (settling.tasks.sensor).
# Schema: settling.tasks.sensor.experiment.SensorFusionConfig.
defaults:
  - /schema@_global_: sensor_fusion
  - /task@task: sensor
  - /operator@operator: sensor
  - _self_

name: sensor_fusion
_target_: settling.tasks.sensor.experiment.SensorFusion
threads: 1          # tiny tensors: one thread is fastest

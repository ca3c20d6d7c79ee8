# Conflicting-evidence sensor fusion (settling.tasks.sensor.SensorConfig).
defaults:
  - /task_schema@_here_: sensor   # every key of the task, typed (its class's Config)
  - _self_

_target_: settling.tasks.sensor.task.SensorTask
sigma: 1.0
dim: 1

# Conflicting-evidence sensor fusion (settling.tasks.sensor.SensorConfig).
_target_: settling.tasks.sensor.task.SensorTask
sigma: 1.0
dim: 1

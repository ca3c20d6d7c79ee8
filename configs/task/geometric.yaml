# The paper's A-to-B task around two obstacles (settling.tasks.geometric.task.GeometricConfig).
defaults:
  - /task_schema@_here_: geometric   # every key of the task, typed (its class's Config)
  - _self_

_target_: settling.tasks.geometric.task.GeometricTask
state: spline        # the 7 released control-point heights ('waypoints': the 40 x 2 array)
lam_obs: 80.0        # weight of the obstacle barrier
lam_smooth: 0.0      # weight of the smoothness term in the constraint energy

# A three-link planar arm from a start to a goal configuration among K discs (settling.tasks.arm.task.ArmConfig):
# the arm, its discs, its analytic energy, the planner that makes the demonstrations, and the data of its models.
defaults:
  - /task_schema@_here_: arm   # every key of the task, typed (its class's Config)
  - _self_

_target_: settling.tasks.arm.task.ArmTask
k_max: 8
train_ks: [2, 3, 4]
data: {contexts: 400, heldout: 60}
planner: {starts: 12}

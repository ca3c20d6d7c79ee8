# K circular obstacles between start and goal (settling.tasks.slalom.task.SlalomConfig): the family, its
# analytic energy, the planner that makes the demonstrations, and the data of the learned models.
defaults:
  - /task_schema@_here_: slalom   # every key of the task, typed (its class's Config)
  - _self_

_target_: settling.tasks.slalom.task.SlalomTask
k_max: 10
train_ks: [2, 3, 4, 5, 6]

# The 7-DoF Franka Panda on the MotionBenchMaker problems (settling.tasks.panda.config.PandaConfig): 50 test
# problems per family, the training problems made from the other 50, the judge, the analytic energy.
defaults:
  - /task_schema@_here_: panda    # every key of the task, typed (its class's Config)
  - _self_

_target_: settling.tasks.panda.task.PandaTask
pairs:
  near_sigmas: [0.03, 0.08]     # the critic's judge-labelled near misses (rad), 2 of each per demonstration

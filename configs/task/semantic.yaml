# Semantic ambiguity: weights over candidate readings (settling.tasks.semantic.task.SemanticConfig).
defaults:
  - /task_schema@_here_: semantic   # every key of the task, typed (its class's Config)
  - _self_

_target_: settling.tasks.semantic.task.SemanticTask
temperature: 0.05

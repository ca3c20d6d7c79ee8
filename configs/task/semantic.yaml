# Semantic ambiguity: weights over candidate readings (settling.tasks.semantic.task.SemanticConfig).
_target_: settling.tasks.semantic.task.SemanticTask
temperature: 0.05

"""The many-mode slalom follow-up (paper section 8): data, mode-preserving baselines, training.

``settling.tasks.slalom`` holds the task; ``settling.experiments.slalom`` the report.
"""

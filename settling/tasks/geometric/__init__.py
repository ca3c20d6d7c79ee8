"""The paper's geometric A-to-B task: ``core`` (constants, contexts, validity, metrics), ``task``
(``GeometricTask`` for the harness), ``data`` (training data), ``baselines`` (the paper's comparison
operators) and the figures (``plots``, ``plots_learned``)."""

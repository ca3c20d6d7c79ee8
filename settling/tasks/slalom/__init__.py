"""The many-mode slalom task: ``core`` (the family, contexts, validity, homotopy classes), ``planner``
(the analytic energy and the demonstrations), ``data`` (training and evaluation sets), ``pairs`` (the
critic's pairs), ``task`` (``SlalomTask`` for the harness), ``plots`` and ``report`` (its tables)."""

"""Gradient alignment of a learned energy against the analytic one, and Lemma 2 checked step by step:
``lemma`` (delta, the recorder along a settling run, the report) and ``lipschitz`` (the constant L)."""
from settling.alignment.lemma import (
    AlignmentRecorder,
    alignment_report,
    alignment_values,
    cosine,
    fit_scale,
    lemma_counts,
    relative_error,
)
from settling.alignment.lipschitz import (
    barrier_crossings,
    find_barriers,
    hessian,
    local_lipschitz,
    segment_lipschitz,
)

__all__ = ["AlignmentRecorder", "alignment_report", "alignment_values", "cosine", "fit_scale", "lemma_counts",
           "relative_error", "barrier_crossings", "find_barriers", "hessian", "local_lipschitz", "segment_lipschitz"]

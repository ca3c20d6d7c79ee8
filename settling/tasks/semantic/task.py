"""Illustration II of the paper: semantic ambiguity as settling over weights on candidate readings.

The state is a vector of K logits, theta (B, K); the weights on the candidate interpretations are
p = softmax(theta). With similarity scores s (B, K) and temperature T, the energy is

    E(theta) = - sum_k p_k s_k / T  +  sum_k p_k log p_k  -  alpha * sum_k p_k^2

- stage 1 (alpha = 0) is strictly convex in p: its one minimum is the calibrated state softmax(s / T),
  which is exactly the static similarity-weighted aggregate;
- stage 2 adds the commitment term alpha * (1 - sum p^2). For K = 2 and p = ((1 + m) / 2, (1 - m) / 2),
  stationarity reads atanh(m) = alpha m + h with h = (s1 - s2) / 2T (the Curie-Weiss equation): with
  equal scores the ambiguous state m = 0 loses stability at alpha_c = 1 and settling selects a branch.

``SemanticTask`` gives the harness the candidate sets as contexts, the logits as a plain state, the
uniform state as the proposal and the commitment energy; ``TwoStageSettling`` is its Settling: stage 1
(alpha = 0) from the proposal, then stage 2 (the context's alpha) from the stage-1 state after a
one-time tie-break. Also here: the pitchfork normal form behind the paper's analytical reference
panel. The item file and the embedding model are ``settling.tasks.semantic.embedding``.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Optional

import numpy as np
import torch
from scipy.optimize import brentq

from settling.context import BatchedContext
from settling.energies.base import Energy
from settling.errors import require
from settling.methods.base import Method, MethodOutput
from settling.states import Euclidean
from settling.tasks.base import Task


@dataclass(frozen=True)
class CandidateContext(BatchedContext):
    """A batch of candidate sets: similarity scores, temperature and commitment strength."""

    scores: torch.Tensor                   # (B, K) similarity of the query to each candidate
    alpha: torch.Tensor                    # (B,)   commitment strength (0: stage 1)
    temperature: float
    seeds: torch.Tensor                    # (B,)   int64: names each row's tie-break stream
    anchor: Optional[torch.Tensor] = None  # (B, K) unused by the energies here; kept for ProposalAnchor

    def with_alpha(self, alpha) -> "CandidateContext":
        return replace(self, alpha=torch.as_tensor(alpha, dtype=self.scores.dtype, device=self.scores.device)
                       .expand(len(self)).clone())


def candidate_context(scores, temperature: float, alpha=0.0, seed: int = 0, dtype=torch.float64,
                      device=None) -> CandidateContext:
    s = torch.as_tensor(np.asarray(scores), dtype=dtype, device=device)          # (B, K)
    return CandidateContext(s, torch.full((s.shape[0],), float(alpha), dtype=dtype, device=device), float(temperature),
                            torch.arange(seed, seed + s.shape[0], dtype=torch.int64, device=device))


class CommitmentEnergy(Energy):
    """-sum p s / T + sum p log p - alpha sum p^2 over p = softmax(theta), theta the (B, K) state."""

    def forward(self, state, context):
        logp = torch.log_softmax(state, dim=1)                                   # (B, K)
        p = logp.exp()
        return (-(p * context.scores).sum(1) / context.temperature + (p * logp).sum(1)
                - context.alpha * p.pow(2).sum(1))

    def energy_and_grad(self, state, context):
        logp = torch.log_softmax(state, dim=1)                                   # (B, K)
        p = logp.exp()
        alpha = context.alpha[:, None]                                           # (B, 1)
        e = -(p * context.scores).sum(1) / context.temperature + (p * logp).sum(1) - context.alpha * p.pow(2).sum(1)
        dp = -context.scores / context.temperature + logp + 1.0 - 2.0 * alpha * p   # (B, K) dE/dp
        g = p * (dp - (p * dp).sum(1, keepdim=True))                             # J^T dE/dp, J = diag(p) - p p^T
        return e, g


@dataclass(frozen=True)
class NormalFormContext(BatchedContext):
    """The pitchfork normal form's control parameter per row."""

    lam: torch.Tensor                      # (B,) ambiguity lambda
    lam_c: float
    seeds: torch.Tensor                    # (B,)
    anchor: Optional[torch.Tensor] = None



class PitchforkNormalForm(Energy):
    """E(x) = x^4 / 4 - (lam - lam_c) x^2 / 2 on a (B, 1) state: stable branches |x| = sqrt([lam - lam_c]+)."""

    def forward(self, state, context):
        x = state[:, 0]
        return 0.25 * x.pow(4) - 0.5 * (context.lam - context.lam_c) * x.pow(2)

    def energy_and_grad(self, state, context):
        x = state[:, 0]
        mu = context.lam - context.lam_c
        return 0.25 * x.pow(4) - 0.5 * mu * x.pow(2), (x.pow(3) - mu * x)[:, None]


# --- closed forms ----------------------------------------------------------------------------------

def pitchfork_reference(lam, lam_c: float, m0: float, beta: float) -> np.ndarray:
    """The paper's m(lambda) = m0 + beta sqrt([lambda - lambda_c]+)."""
    return m0 + beta * np.sqrt(np.clip(np.asarray(lam, dtype=np.float64) - lam_c, 0.0, None))


def curie_weiss_branch(alpha: float, h: float = 0.0, sign: float = 1.0) -> float:
    """The stable root of m = tanh(alpha m + h) on the side ``sign`` (brentq); 0 when alpha <= 1, h = 0."""
    f = lambda m: m - math.tanh(alpha * m + h)  # noqa: E731
    if h == 0.0 and alpha <= 1.0:
        return 0.0
    lo, hi = (1e-12, 1.0) if sign > 0 else (-1.0, -1e-12)
    if f(lo) * f(hi) > 0:
        raise ValueError(f"no root of m = tanh({alpha} m + {h}) with sign {sign}")
    return brentq(f, lo, hi, xtol=1e-15, rtol=1e-15, maxiter=500)


# --- the task and its two-stage Settling ----------------------------------------------------------------
class ZeroState(torch.nn.Module):
    """The undecided state: zero logits (equal weight on every candidate), or a zero ``dim``-vector."""

    def __init__(self, dim: Optional[int] = None):
        super().__init__()
        self.dim = dim

    def forward(self, context) -> torch.Tensor:
        dim = self.dim if self.dim is not None else context.scores.shape[1]
        return torch.zeros(len(context), dim, dtype=context.dtype, device=context.device)


class TwoStageSettling(Method):
    """Stage 1 settles ``stage1`` (alpha = 0: the calibrated state) from its proposal; stage 2 relaxes
    ``stage2`` from the stage-1 state on the context's own alpha, after its one-time tie-break."""

    def __init__(self, space, stage1, stage2):
        self.space, self.stage1, self.stage2 = space, stage1, stage2

    def __call__(self, contexts, generator=None) -> MethodOutput:
        first = self.stage1(contexts.with_alpha(0.0), generator)
        out = self.stage2.relax(first.info["state"], contexts, generator)
        out.info["stage1"] = first.info
        out.diverged = out.diverged | first.diverged
        return out


@dataclass
class SemanticConfig:
    """Candidate readings scored by similarity, weighted by softmax(theta) at ``temperature`` T."""

    _target_: str = "settling.tasks.semantic.task.SemanticTask"   # the task's class
    temperature: float = 0.05        # T in the calibrated state softmax(similarity / T)

    def __post_init__(self):
        require(self.temperature > 0, "temperature", "> 0", self.temperature)


class SemanticTask(Task):
    """Contexts are candidate sets (scores, commitment alpha); the state is the logits over the candidates."""

    name = "semantic"
    Config = SemanticConfig

    def __init__(self, cfg: SemanticConfig = None, *, dtype=torch.float64, device="cpu", progress: bool = True):
        self.cfg = SemanticConfig() if cfg is None else cfg
        self.dtype, self.device = dtype, device
        self.space = None            # the number of candidates is the contexts'; see ``space_for``

    def space_for(self, contexts) -> Euclidean:
        return Euclidean(contexts.scores.shape[1])

    def contexts(self, scores, alpha=0.0, *, seeds=None) -> CandidateContext:
        ctx = candidate_context(scores, self.cfg.temperature, dtype=self.dtype, device=self.device)
        if seeds is not None:
            ctx = replace(ctx, seeds=torch.as_tensor(np.asarray(seeds), dtype=torch.int64, device=self.device))
        return ctx.with_alpha(alpha)

    def analytic_energy(self):
        return CommitmentEnergy()

    def mean_proposal(self):
        return ZeroState()

    def score(self, output, contexts) -> dict:
        p = torch.softmax(output.paths, 1)
        return {"valid": ~output.diverged, "diverged": output.diverged, "weights": p}

    def summarise(self, per_context: dict, contexts) -> dict:
        return {"n": len(contexts), "diverged": int(per_context["diverged"].sum())}


# --- the measured panel's statistics -------------------------------------------------------------------
def flip_points(m: np.ndarray, lam: np.ndarray) -> np.ndarray:
    """(I,) first lambda where m_i(lambda) (> 0: ground truth ahead of the hard distractor) turns <= 0,
    interpolated linearly between grid points; 0 when already <= 0 at lambda = 0, nan when it never flips."""
    out = np.full(m.shape[0], np.nan)
    for i, row in enumerate(m):
        neg = np.flatnonzero(row <= 0)
        if len(neg) == 0:
            continue
        j = int(neg[0])
        out[i] = lam[0] if j == 0 else lam[j - 1] + (lam[j] - lam[j - 1]) * row[j - 1] / (row[j - 1] - row[j])
    return out


def bootstrap_median(x: np.ndarray, n: int, seed: int) -> list:
    """95% percentile interval of the median of ``x`` over ``n`` resamples (default_rng(seed))."""
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(x), size=(n, len(x)))
    med = np.median(x[idx], axis=1)
    return [float(np.percentile(med, 2.5)), float(np.percentile(med, 97.5))]

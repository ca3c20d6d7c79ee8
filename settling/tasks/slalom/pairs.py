"""The slalom critic's training pairs: positive and negative states of the same context, labelled by rule.

``critic_pairs`` builds them from a split's demonstrations (``settling.tasks.slalom.data.Split``);
``PairsConfig`` says what is a positive and what is a negative (``negatives='quality'`` adds valid but
longer paths to the invalid ones; ``'invalid_only'`` is the paper's labelling).
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import List

import numpy as np
import torch

from settling.errors import ConfigError, require
from settling.tasks.base import CriticPairs
from settling.tasks.paths import path_length
from settling.tasks.slalom.core import class_init_paths, clearances, task_space


@dataclass
class PairsConfig:
    """How the critic's pairs are drawn from the demonstrations, and what counts as a negative."""

    positive_margin: float = 0.02          # positives clear every obstacle by clearance + this
    positive_length_ratio: float = 1.05    # demonstrations longer than this x the shortest are negatives
    quality_gap: float = 0.05              # an inflated demonstration this much longer is a negative
    inflate: List[float] = field(default_factory=lambda: [1.2, 2.0])   # inflation factors away from y = 0
    pos_noise: float = 0.005               # std of the noise added to positives
    noise_scales: List[float] = field(default_factory=lambda: [0.03, 0.1, 0.2])   # of the noisy candidates
    candidates_per_context: int = 48   # candidates drawn per context
    positives_per_context: int = 8   # positives kept per context
    negatives_per_context: int = 16   # negatives kept per context
    # 'quality': negatives are invalid states AND valid but longer ones (longer-class, inflated, mined-long
    # demonstrations), positives only short-class demonstrations (a path-quality term the paper's loss lacks);
    # 'invalid_only': the paper's s- not in V(c): negatives fail the validity rule (also when mined), and every
    # valid demonstration of any class may be a positive (positive_margin still applies).
    negatives: str = "quality"   # 'quality' (invalid or longer) or 'invalid_only' (the paper's)

    def __post_init__(self):
        require(self.negatives in ("quality", "invalid_only"), "negatives", "'quality' or 'invalid_only'",
                self.negatives)
        for key in ("candidates_per_context", "positives_per_context", "negatives_per_context"):
            require(getattr(self, key) >= 1, key, ">= 1", getattr(self, key))
        for key in ("positive_margin", "quality_gap", "pos_noise"):
            require(getattr(self, key) >= 0, key, ">= 0", getattr(self, key))
        require(self.positive_length_ratio >= 1, "positive_length_ratio", ">= 1", self.positive_length_ratio)
        require(len(self.noise_scales) >= 1 and min(self.noise_scales) >= 0, "noise_scales",
                "a non-empty list of values >= 0", list(self.noise_scales))
        require(len(self.inflate) == 2 and 0 < self.inflate[0] <= self.inflate[1], "inflate", "[low, high] > 0",
                list(self.inflate))


def critic_pairs(split, tc, rng: np.random.Generator, c: PairsConfig, init_offset: float) -> CriticPairs:
    """Positive and negative states per context, from the demonstrations, labelled by rule:

    - positive: a demonstration (+ noise of std ``pos_noise``) that clears every obstacle by
      clearance + ``positive_margin``, and whose class is no longer than ``positive_length_ratio``
      times the context's shortest demonstration;
    - negative: anything that fails the validity rule, any longer-class demonstration (when the
      ratio is finite), and any 'inflated' demonstration (pushed away from the line y = 0 by a
      factor in ``inflate``) whose path is ``quality_gap`` longer than the one it came from.
    Candidates: demonstrations + noise at several scales, mixtures of two demonstrations of the same
    context (mean-collapse states), class initialisations of random (also infeasible) classes, and
    inflated demonstrations.

    ``negatives='invalid_only'`` is the paper's labelling (s+ in V(c), s- not in V(c)): a negative is a
    candidate that fails the validity rule and nothing else (no longer-class, inflated or long noisy
    demonstrations), and every demonstration, of any class, may be a positive (``positive_length_ratio``
    is not used; ``positive_margin`` still is). The candidates and the random draws are the same.
    """
    quality = c.negatives == "quality"
    space = task_space(tc)
    C, D = len(split.ctx), space.dim
    interior = space.interior().double()
    by_ctx = [torch.nonzero(split.ci == b).flatten() for b in range(C)]
    has = torch.tensor([len(ix) > 0 for ix in by_ctx])
    P, Q, n = c.positives_per_context, c.negatives_per_context, c.candidates_per_context
    pos_all, neg_all, keep = [], [], []
    for b in range(C):
        ix = by_ctx[b]
        if len(ix) == 0:
            continue
        demos = split.states[ix]
        short = split.length[ix] <= c.positive_length_ratio * split.shortest[b]
        if not quality:
            short = torch.ones_like(short)
        one = split.ctx[torch.full((n,), b)]
        pick = torch.as_tensor(rng.integers(0, len(ix), n))
        kind = rng.integers(0, 4, n)
        scale = torch.as_tensor(rng.choice(np.asarray(list(c.noise_scales)), n))[:, None]
        noise = torch.as_tensor(rng.normal(0, 1, (n, D))) * interior
        base = demos[pick].clone()
        t = torch.as_tensor(rng.uniform(0.2, 0.8, (n, 1)))
        other = demos[torch.as_tensor(rng.integers(0, len(ix), n))]
        mixed = t * base + (1 - t) * other
        k_obs = int(one.n_obstacles[0])
        codes = torch.as_tensor(rng.integers(0, 1 << k_obs, n))
        inits = space.encode(class_init_paths(one, codes, tc.n_waypoints, init_offset))
        infl = torch.as_tensor(rng.uniform(*c.inflate, (n, 1)))
        cands = torch.where(torch.as_tensor(kind == 0)[:, None], base + scale * noise,
                torch.where(torch.as_tensor(kind == 1)[:, None], mixed + 0.3 * scale * noise,
                torch.where(torch.as_tensor(kind == 2)[:, None], inits + 0.3 * scale * noise, base * infl)))
        wp = space.decode(cands)
        clr = clearances(wp, one).flatten(1).amin(1)
        valid = clr >= tc.clearance
        length = path_length(wp)
        from_short = short[pick]
        inflated = torch.as_tensor(kind == 3) & (length >= (1 + c.quality_gap) * split.length[ix][pick])
        negative = ~valid | inflated | (torch.as_tensor(kind == 0) & ~from_short & (scale[:, 0] <= min(c.noise_scales)))
        if not quality:
            negative = ~valid
        # Positives: the short demonstrations themselves plus small noise.
        pd = demos[short]
        pj = torch.as_tensor(rng.integers(0, len(pd), 4 * P))
        pc = pd[pj] + c.pos_noise * torch.as_tensor(rng.normal(0, 1, (4 * P, D))) * interior
        pv = clearances(space.decode(pc), split.ctx[torch.full((4 * P,), b)]).flatten(1).amin(1) >= tc.clearance + c.positive_margin
        longer = demos[~short]
        neg_pool = torch.cat((cands[negative], longer)) if len(longer) else cands[negative]
        if pv.sum() == 0 or len(neg_pool) == 0:
            continue
        pos_all.append(pc[pv][torch.as_tensor(rng.integers(0, int(pv.sum()), P))])
        neg_all.append(neg_pool[torch.as_tensor(rng.integers(0, len(neg_pool), Q))])
        keep.append(b)
    if not keep:
        raise ConfigError(f"the critic has no training pairs: no context has both a positive and a negative. Positives "
                          f"must clear every obstacle by clearance + positive_margin = {tc.clearance + c.positive_margin}, "
                          f"but demonstrations only clear by about task.energy.margin = {tc.energy.margin}; lower "
                          f"task.pairs.positive_margin")
    keep = torch.as_tensor(keep, dtype=torch.long)
    ctx = replace(split.ctx[keep], reference_length=split.shortest[keep])     # the mining rule reads the shortest
    return CriticPairs(split.feats[keep], torch.stack(pos_all).float(), torch.stack(neg_all).float(), ctx,
                       info={"dropped_contexts": int(C - len(keep)), "contexts_without_demos": int((~has).sum())})

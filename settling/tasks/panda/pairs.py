"""The Panda critic's (positive, negative) pairs: one demonstration per training context as its positive, the
straight line and smooth bends of it as negatives, and, where ``pairs.near_sigmas`` asks, small bends the judge
labels (a valid one is one more positive, a rejected one one more negative)."""
from __future__ import annotations

import math

import numpy as np
import torch

from settling.tasks.base import CriticPairs
from settling.tasks.panda import problems as P


def smooth_noise(n: int, waypoints: int, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """(n, W - 2, 7): sum_k a_k sin(k pi t) over the free waypoints, k = 1..3, a_k ~ N(0, sigma) per joint."""
    t = np.linspace(0, 1, waypoints)[1:-1]
    basis = np.stack([np.sin(k * math.pi * t) for k in (1, 2, 3)])               # (3, W - 2)
    return np.einsum("kw,nkj->nwj", basis, rng.normal(0, sigma, (n, 3, P.ARM)))


def bent(states: torch.Tensor, waypoints: int, sigma: float, rng: np.random.Generator) -> torch.Tensor:
    """(C, D) the states (C, D) bent by ``smooth_noise`` of amplitude ``sigma``, one draw each."""
    return states + torch.tensor(smooth_noise(len(states), waypoints, sigma, rng), dtype=states.dtype).flatten(1)


def critic_pairs(ctx, states, ci, pairs, waypoints: int, judge_paths, dtype, rng) -> CriticPairs:
    """One positive per context with a demonstration (its first; ``states`` (M, D) of contexts ``ci`` (M,)), and the
    negatives of ``pairs`` (``PairsConfig``); ``judge_paths(paths, ctx)`` labels the near misses."""
    first = {}
    for m, c in enumerate(ci.tolist()):
        first.setdefault(c, m)
    cs = sorted(first)
    pos = states[[first[c] for c in cs]]                                         # (C, D)
    C, D = pos.shape
    negs = [torch.zeros(C, D, dtype=pos.dtype)]                                  # the straight line
    for sigma in pairs.sigmas:
        for _ in range(pairs.per_sigma):
            negs.append(bent(pos, waypoints, sigma, rng))
    sub = ctx[torch.tensor(cs, dtype=torch.long)]
    positives, negatives = pos[:, None], torch.stack(negs, 1)
    info = {"contexts": C, "negatives": len(negs)}
    if pairs.near_sigmas:
        positives, negatives, info["near"] = near_misses(sub, positives, negatives, pairs, waypoints, judge_paths,
                                                         dtype, rng)
    return CriticPairs(sub.features(), positives, negatives, sub, info=info)


def near_misses(ctx, positives, negatives, pairs, waypoints: int, judge_paths, dtype, rng):
    """(positives (C, 1 + K, D), negatives (C, Q + K, D), counts): the K near-miss bends of ``pairs`` of each
    demonstration, judged; the valid ones fill positive slots, the rejected ones negative slots, in draw order
    (empty slots: the demonstration; the context's bent negatives, in turn)."""
    C, _, D = positives.shape
    pos = positives[:, 0]
    bends = [bent(pos, waypoints, sigma, rng) for sigma in pairs.near_sigmas for _ in range(pairs.near_per_sigma)]
    near = torch.stack(bends, 1)                                                     # (C, K, D)
    K = near.shape[1]
    rep = ctx[torch.arange(C).repeat_interleave(K)]
    valid = judge_paths(rep.path(near.reshape(C * K, D).to(dtype)), rep)["valid"].reshape(C, K)
    extra_pos, extra_neg = pos[:, None].repeat(1, K, 1), torch.empty(C, K, D, dtype=pos.dtype)
    Q = negatives.shape[1]
    for c in range(C):
        good, bad = near[c, valid[c]], near[c, ~valid[c]]
        extra_pos[c, :len(good)] = good
        fill = negatives[c, 1 + torch.arange(K - len(bad)) % (Q - 1)]        # Q >= 2: the line and a bend at least
        extra_neg[c] = torch.cat((bad, fill))
    counts = {"bends": C * K, "valid": int(valid.sum()), "rejected": int((~valid).sum())}
    return torch.cat((positives, extra_pos), 1), torch.cat((negatives, extra_neg), 1), counts

"""Training data of the paper task's learned models, generated deterministically and cached.

Training contexts come from ``numpy.random.SeedSequence(seed, spawn_key=(TRAIN_SPAWN_KEY,))``.
Every evaluation context and method stream is ``default_rng(i)`` for an integer ``i``, whose
SeedSequence has an empty spawn key, so no evaluation stream can coincide with a training one.

Labels come from the validity rule (``settling.tasks.geometric.core.is_valid``), never from which
generator produced a state. The file format is documented in ``data/README.md``.

- ``demonstrations(cfg, space)``: each training context with ``samples_per_context`` draws from the two
  designated modes: what every model fitted to demonstrations (MSE proposal, MDN, DDPM, IBC, flow) learns;
- ``critic_pairs(cfg, space)``: positive and negative states of the same context, for the margin critic.
"""
from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import List

import numpy as np
import torch

from settling.cache import cached, spec_digest
from settling.errors import require
from settling.resources import require_memory
from settling.tasks.base import CriticPairs, Demonstrations, training_rng
from settling.tasks.geometric.core import (
    CLEARANCE,
    NOMINAL_CENTRES,
    GeometricContext,
    clearances,
    designated_modes,
    waypoint_x,
)

FORMAT_VERSION = 1


@dataclass
class DataConfig:
    """The paper task's training data: the stream, the proposal's demonstrations, the critic's pairs."""

    seed: int = 0                       # the training stream (its spawn key keeps it apart from evaluation seeds)
    n_contexts: int = 2000   # training contexts
    heldout_contexts: int = 200         # held out from the same training stream, for the held-out scores
    jitter: float = 0.25                # wider than the evaluation's 0.08
    samples_per_context: int = 4        # demonstrations: draws from both designated modes per context ...
    mode_noise: float = 0.02            # ... plus noise of this std
    candidates_per_context: int = 48    # critic pairs: candidates per context, labelled by the validity rule
    positives_per_context: int = 8   # critic pairs: positives kept per context
    negatives_per_context: int = 8   # critic pairs: negatives kept per context
    positive_margin: float = 0.02       # positives need clearance >= 0.02 + this (0: the plain rule)
    noise_scales: List[float] = field(default_factory=lambda: [0.05, 0.15, 0.3])   # noise stds of the critic's candidates
    cache_dir: str = "data/cache"       # where the generated data is cached

    def __post_init__(self):
        for key in ("n_contexts", "samples_per_context", "candidates_per_context", "positives_per_context",
                    "negatives_per_context"):
            require(getattr(self, key) >= 1, key, ">= 1", getattr(self, key))
        for key in ("heldout_contexts", "jitter", "mode_noise", "positive_margin"):
            require(getattr(self, key) >= 0, key, ">= 0", getattr(self, key))
        # The critic data holds candidates_per_context states per context, each labelled through its path.
        per_context = (self.candidates_per_context + self.samples_per_context) * 40 * 2 * 8 * 4
        require_memory("n_contexts", self.n_contexts, (self.n_contexts + self.heldout_contexts) * per_context)


def training_contexts(cfg, n: int, *, offset: int = 0) -> GeometricContext:
    """``n`` training layouts from the training stream; ``offset`` skips the first ones (held-out split)."""
    rng = training_rng(cfg.seed)
    jit = rng.uniform(-cfg.jitter, cfg.jitter, (offset + n, 2))[offset:]
    centres = np.tile(np.asarray(NOMINAL_CENTRES), (n, 1, 1))
    centres[:, :, 1] += jit
    # Ids below zero: these are not evaluation seeds and have no method streams.
    ids = -(1 + offset + np.arange(n))
    return GeometricContext(torch.as_tensor(centres), torch.as_tensor(ids, dtype=torch.int64))


def _mode_states(space, n_waypoints=40) -> torch.Tensor:
    upper, lower = designated_modes(n_waypoints)
    return space.encode(torch.as_tensor(np.stack((upper, lower))))         # (2, D)


def proposal_dataset(cfg, space, ctx: GeometricContext, rng: np.random.Generator) -> dict:
    """(features, targets): each context paired with draws from both designated modes (+ noise)."""
    modes = _mode_states(space)                                             # (2, D)
    C, S = len(ctx), cfg.samples_per_context
    which = rng.integers(0, 2, (C, S))
    noise = rng.normal(0.0, cfg.mode_noise, (C, S, space.dim)) * space.interior().numpy()
    targets = modes[torch.as_tensor(which)] + torch.as_tensor(noise)        # (C, S, D)
    return {"features": ctx.features().repeat_interleave(S, 0), "targets": targets.reshape(C * S, space.dim),
            "mode": torch.as_tensor(which.reshape(-1))}


def critic_candidates(space, ctx: GeometricContext, n: int, noise_scales, rng) -> torch.Tensor:
    """(C, n, D) states from five generators; which generator made a state is not recorded."""
    C, D = len(ctx), space.dim
    x = waypoint_x(space.n_waypoints)
    interior = space.interior().numpy()
    modes = _mode_states(space).numpy()                                     # (2, D)
    bump_l = np.exp(-(((x + 0.4) / 0.38) ** 2))
    bump_r = np.exp(-(((x - 0.4) / 0.38) ** 2))
    kind = rng.integers(0, 5, (C, n))
    scale = rng.choice(np.asarray(noise_scales, dtype=float), (C, n))
    out = np.zeros((C, n, D))
    # 0: a designated mode + noise; 1: between the modes (t in [0, 1]) + small noise;
    # 2: above/below each obstacle independently (all four homotopy classes); 3: broad noise;
    # 4: a designated mode scaled toward the mean (the lower bound of each basin).
    m = rng.integers(0, 2, (C, n))
    t = rng.uniform(0.0, 1.0, (C, n, 1))
    amp = rng.uniform(0.3, 1.4, (C, n, 2)) * rng.choice([-1.0, 1.0], (C, n, 2)) * 0.72
    ys = amp[..., :1] * bump_l + amp[..., 1:] * bump_r                      # (C, n, N)
    wp = np.stack((np.broadcast_to(x, ys.shape), ys), -1).reshape(C * n, -1, 2)
    mixed = space.encode(torch.as_tensor(wp)).numpy().reshape(C, n, D)
    shrink = rng.uniform(0.0, 1.2, (C, n, 1))
    cands = {
        0: modes[m],
        1: t * modes[0] + (1 - t) * modes[1],
        2: mixed,
        3: np.zeros((C, n, D)),
        4: shrink * modes[m],
    }
    for k, base in cands.items():
        out = np.where((kind == k)[..., None], base, out)
    noise_scale = np.where(kind == 3, 0.5, np.where(kind == 1, 0.3 * scale, scale))[..., None]
    out = out + rng.normal(0.0, 1.0, (C, n, D)) * noise_scale * interior
    return torch.as_tensor(out)


def critic_dataset(cfg, space, ctx: GeometricContext, rng: np.random.Generator) -> dict:
    """Positive and negative states in the same context, labelled by the validity rule.

    A positive clears every obstacle by at least 0.02 + ``positive_margin``; a negative fails the
    plain rule (< 0.02); states in between are dropped. Contexts lacking either side are dropped.
    """
    C, n = len(ctx), cfg.candidates_per_context
    cands = critic_candidates(space, ctx, n, cfg.noise_scales, rng)         # (C, n, D)
    rep = ctx[torch.arange(C).repeat_interleave(n)]
    clr = clearances(space.decode(cands.reshape(C * n, -1)), rep).flatten(1).amin(1).reshape(C, n)
    pos = clr >= CLEARANCE + cfg.positive_margin
    neg = clr < CLEARANCE
    P, Q = cfg.positives_per_context, cfg.negatives_per_context
    keep = (pos.sum(1) > 0) & (neg.sum(1) > 0)
    pos_states, neg_states = [], []
    for c in torch.nonzero(keep).flatten().tolist():
        pi, ni = torch.nonzero(pos[c]).flatten(), torch.nonzero(neg[c]).flatten()
        pos_states.append(cands[c, pi[torch.as_tensor(rng.integers(0, len(pi), P))]])
        neg_states.append(cands[c, ni[torch.as_tensor(rng.integers(0, len(ni), Q))]])
    kept = torch.nonzero(keep).flatten()
    return {"features": ctx.features()[kept], "centres": ctx.centres[kept],
            "positives": torch.stack(pos_states), "negatives": torch.stack(neg_states),     # (C', P, D), (C', Q, D)
            "candidate_valid_fraction": float((clr >= CLEARANCE).double().mean()),
            "dropped_contexts": int((~keep).sum())}


def load_or_build(cfg: DataConfig, space, kind: str) -> dict:
    """The '{kind}' dataset ('proposal' or 'critic') of ``cfg`` on ``space``: from the cache if it is valid,
    else generated and cached (``settling.cache``: the file records its spec and a checksum; a damaged or
    mismatched file is named in a warning and rebuilt). Returns {'train', 'heldout', 'spec', 'checksum'}."""
    if kind not in ("proposal", "critic"):
        raise ValueError(f"unknown dataset kind {kind!r} (expected 'proposal' or 'critic')")
    spec = {"kind": kind, "format_version": FORMAT_VERSION, "state": space.spec()["kind"],
            **{k: v for k, v in asdict(cfg).items() if k != "cache_dir"}}
    digest = spec_digest({**spec, "v": FORMAT_VERSION})
    path = Path(cfg.cache_dir) / f"{kind}-{digest}.pt"

    def build():
        make = proposal_dataset if kind == "proposal" else critic_dataset
        train_ctx = training_contexts(cfg, cfg.n_contexts)
        held_ctx = training_contexts(cfg, cfg.heldout_contexts, offset=cfg.n_contexts) if cfg.heldout_contexts else None
        rng = training_rng(cfg.seed + 1)
        return {"train": make(cfg, space, train_ctx, rng),
                "heldout": make(cfg, space, held_ctx, rng) if held_ctx is not None else None}

    return cached(path, spec, build, key="task.data.cache_dir")


def demonstrations(cfg: DataConfig, space) -> tuple[Demonstrations, Demonstrations]:
    """(train, held out): each training context with ``samples_per_context`` draws from the two designated
    modes (the held-out split is the training one when ``heldout_contexts`` is 0)."""
    data = load_or_build(cfg, space, "proposal")
    S = cfg.samples_per_context
    splits = [(data["train"], training_contexts(cfg, cfg.n_contexts))]
    if data["heldout"] is not None:
        splits.append((data["heldout"], training_contexts(cfg, cfg.heldout_contexts, offset=cfg.n_contexts)))
    out = [Demonstrations(ctx, d["targets"], torch.arange(len(ctx)).repeat_interleave(S), code=d["mode"])
           for d, ctx in splits]
    return out[0], out[-1]


def critic_pairs(cfg: DataConfig, space) -> tuple[CriticPairs, CriticPairs]:
    """(train, held out) critic pairs; a mined context is rebuilt from its stored centres (seed -(1 + i))."""
    data = load_or_build(cfg, space, "critic")

    def pairs(d):
        ctx = GeometricContext(d["centres"].double(), -(1 + torch.arange(len(d["centres"]))).to(torch.int64))
        return CriticPairs(d["features"], d["positives"], d["negatives"], ctx,
                           info={k: d[k] for k in ("dropped_contexts", "candidate_valid_fraction")})

    train = pairs(data["train"])
    return train, (pairs(data["heldout"]) if data["heldout"] is not None else train)

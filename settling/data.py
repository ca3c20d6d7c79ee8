"""Training data for the learned proposal and critic, generated deterministically and cached.

Training contexts come from ``numpy.random.SeedSequence(seed, spawn_key=(TRAIN_SPAWN_KEY,))``.
Every evaluation context and method stream is ``default_rng(i)`` for an integer ``i``, whose
SeedSequence has an empty spawn key, so no evaluation stream can coincide with a training one.

Labels come from the validity rule (``settling.tasks.geometric.is_valid``), never from which
generator produced a state. The file format is documented in ``data/README.md``.
"""
from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import List

import numpy as np
import torch

from settling.cache import cached
from settling.errors import require
from settling.resources import require_memory
from settling.states import make_state_space
from settling.tasks.base import Demonstrations
from settling.tasks.geometric import (
    CLEARANCE,
    NOMINAL_CENTRES,
    GeometricContext,
    clearances,
    designated_modes,
    waypoint_x,
)

TRAIN_SPAWN_KEY = 0x5E771E   # marks the training stream; evaluation streams never carry a spawn key
FORMAT_VERSION = 1


@dataclass
class DataConfig:
    seed: int = 0
    state: str = "spline"               # the operator's state parameterisation ('spline' or 'waypoints')
    n_contexts: int = 2000
    heldout_contexts: int = 200         # held out from the same training stream, for ranking accuracy
    jitter: float = 0.25                # wider than the evaluation's 0.08
    # Proposal data: states drawn from both designated modes.
    samples_per_context: int = 4
    mode_noise: float = 0.02
    # Critic data: candidates per context, labelled by the validity rule.
    candidates_per_context: int = 48
    positives_per_context: int = 8
    negatives_per_context: int = 8
    positive_margin: float = 0.02       # positives need clearance >= 0.02 + this (0: the plain rule)
    noise_scales: List[float] = field(default_factory=lambda: [0.05, 0.15, 0.3])
    cache_dir: str = "data/cache"


def check_data_config(cfg) -> None:
    for key in ("n_contexts", "samples_per_context", "candidates_per_context", "positives_per_context",
                "negatives_per_context"):
        require(getattr(cfg, key) >= 1, f"data.{key}", ">= 1", getattr(cfg, key))
    for key in ("heldout_contexts", "jitter", "mode_noise", "positive_margin"):
        require(getattr(cfg, key) >= 0, f"data.{key}", ">= 0", getattr(cfg, key))
    require(cfg.state in ("spline", "waypoints"), "data.state", "'spline' or 'waypoints'", cfg.state)
    # The critic data holds candidates_per_context states per context, each labelled through its path.
    per_context = (cfg.candidates_per_context + cfg.samples_per_context) * 40 * 2 * 8 * 4
    require_memory("data.n_contexts", cfg.n_contexts, (cfg.n_contexts + cfg.heldout_contexts) * per_context)


def training_rng(seed: int) -> np.random.Generator:
    return np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(TRAIN_SPAWN_KEY,)))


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


def _interior(space) -> torch.Tensor:
    return ~space.pin((-1.0, 0.0), (1.0, 0.0)).mask


def proposal_dataset(cfg, ctx: GeometricContext, rng: np.random.Generator) -> dict:
    """(features, targets): each context paired with draws from both designated modes (+ noise)."""
    space = make_state_space(cfg.state)
    modes = _mode_states(space)                                             # (2, D)
    C, S = len(ctx), cfg.samples_per_context
    which = rng.integers(0, 2, (C, S))
    noise = rng.normal(0.0, cfg.mode_noise, (C, S, space.dim)) * _interior(space).numpy()
    targets = modes[torch.as_tensor(which)] + torch.as_tensor(noise)        # (C, S, D)
    return {"features": ctx.features().repeat_interleave(S, 0), "targets": targets.reshape(C * S, space.dim),
            "mode": torch.as_tensor(which.reshape(-1))}


def critic_candidates(space, ctx: GeometricContext, n: int, noise_scales, rng) -> torch.Tensor:
    """(C, n, D) states from five generators; which generator made a state is not recorded."""
    C, D = len(ctx), space.dim
    x = waypoint_x(space.n_waypoints)
    interior = _interior(space).numpy()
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


def critic_dataset(cfg, ctx: GeometricContext, rng: np.random.Generator) -> dict:
    """Positive and negative states in the same context, labelled by the validity rule.

    A positive clears every obstacle by at least 0.02 + ``positive_margin``; a negative fails the
    plain rule (< 0.02); states in between are dropped. Contexts lacking either side are dropped.
    """
    space = make_state_space(cfg.state)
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


def _as_dict(cfg) -> dict:
    if hasattr(cfg, "__dataclass_fields__"):
        return asdict(cfg)
    from omegaconf import OmegaConf
    return OmegaConf.to_container(cfg, resolve=True)


def _cache_path(cfg, kind: str) -> Path:
    spec = {k: v for k, v in _as_dict(cfg).items() if k != "cache_dir"}
    digest = hashlib.sha256(json.dumps({"kind": kind, "v": FORMAT_VERSION, **spec}, sort_keys=True).encode()).hexdigest()[:16]
    return Path(cfg.cache_dir) / f"{kind}-{digest}.pt"


def load_or_build(cfg, kind: str) -> dict:
    """The '{kind}' dataset ('proposal' or 'critic') for ``cfg``: from the cache if it is valid, else
    generated and cached (``settling.cache``: the file records its spec and a checksum; a damaged or
    mismatched file is named in a warning and rebuilt). Returns {'train', 'heldout', 'spec', 'checksum'}."""
    check_data_config(cfg)
    if kind not in ("proposal", "critic"):
        raise ValueError(f"unknown dataset kind {kind!r} (expected 'proposal' or 'critic')")
    spec = {"kind": kind, "format_version": FORMAT_VERSION,
            **{k: v for k, v in _as_dict(cfg).items() if k != "cache_dir"}}

    def build():
        make = proposal_dataset if kind == "proposal" else critic_dataset
        train_ctx = training_contexts(cfg, cfg.n_contexts)
        held_ctx = training_contexts(cfg, cfg.heldout_contexts, offset=cfg.n_contexts) if cfg.heldout_contexts else None
        rng = training_rng(cfg.seed + 1)
        return {"train": make(cfg, train_ctx, rng), "heldout": make(cfg, held_ctx, rng) if held_ctx is not None else None}

    return cached(_cache_path(cfg, kind), spec, build, key="data.cache_dir")


def proposal_demonstrations(cfg) -> tuple[Demonstrations, Demonstrations]:
    """The proposal data as demonstrations (train, held out): each training context with
    ``samples_per_context`` draws from the two designated modes, the data every model that
    fits demonstrations (MSE proposal, MDN, DDPM, IBC) learns from on the paper's task."""
    data = load_or_build(cfg, "proposal")
    S = cfg.samples_per_context
    train_ctx = training_contexts(cfg, cfg.n_contexts)
    splits = [(data["train"], train_ctx)]
    if data["heldout"] is not None:
        splits.append((data["heldout"], training_contexts(cfg, cfg.heldout_contexts, offset=cfg.n_contexts)))
    out = [Demonstrations(ctx, d["targets"], torch.arange(len(ctx)).repeat_interleave(S), code=d["mode"])
           for d, ctx in splits]
    return out[0], out[-1]

"""The paper's geometric A-to-B task (Evidence I): its constants, contexts, the one validity rule,
the metrics and the analytic conditional mean.

Every constant below is the paper's released protocol (docs/protocol.md). Context seed ``i``
always means ``numpy.random.default_rng(i)``, so any seed range is a valid evaluation set.
``settling.tasks.geometric.task.GeometricTask`` bundles these for the harness.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence

import numpy as np
import torch

from settling.context import BatchedContext
from settling.states import StateSpace
from settling.tasks import paths
N_WAYPOINTS = 40
NOMINAL_CENTRES = ((-0.4, 0.0), (0.4, 0.0))
RADIUS = 0.25            # physical obstacle radius
ENERGY_RADIUS = 0.30     # radius the barrier energy acts on (radius + 0.05 safety margin)
CLEARANCE = 0.02         # a path is valid when every waypoint is >= RADIUS + CLEARANCE from every centre
MODE_AMPLITUDE = 0.72
MODE_WIDTH = 0.38


@dataclass(frozen=True)
class GeometricContext(BatchedContext):
    """A batch of obstacle layouts. Energies read ``centres``; the anchor term reads ``anchor``."""

    centres: torch.Tensor                  # (B, K, 2) obstacle centres
    seeds: torch.Tensor                    # (B,) int64 context seed: names the method streams i + 10000, ...
    anchor: Optional[torch.Tensor] = None  # (B, D) centre of the proposal-anchor term, if any

    def features(self) -> torch.Tensor:
        """(B, K) vertical obstacle offsets: the only thing that varies between contexts."""
        return self.centres[..., 1]


def make_contexts(seeds: Sequence[int], jitter: float, *, dtype=torch.float64, device=None) -> GeometricContext:
    """The protocol's contexts: centres[:, 1] += default_rng(seed).uniform(-jitter, jitter, 2)."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("the context set is empty: need at least one seed")
    if jitter < 0:
        raise ValueError(f"jitter must be >= 0, got {jitter}")
    centres = np.tile(np.asarray(NOMINAL_CENTRES, dtype=np.float64), (len(seeds), 1, 1))  # (B, 2, 2)
    for b, seed in enumerate(seeds):
        centres[b, :, 1] += np.random.default_rng(seed).uniform(-jitter, jitter, 2)
    return GeometricContext(torch.as_tensor(centres, dtype=dtype, device=device),
                            torch.as_tensor(seeds, dtype=torch.int64, device=device))


def custom_contexts(centres, *, seeds=None, dtype=torch.float64, device=None) -> GeometricContext:
    """Hand-made layouts (the nominal context, the ambiguity sweep): centres (B, K, 2).

    ``seeds`` (B,) names each context's method streams (i + 10000, ...); default 0 for all.
    """
    centres = torch.as_tensor(np.asarray(centres, dtype=np.float64), dtype=dtype, device=device)
    seeds = np.zeros(centres.shape[0], dtype=np.int64) if seeds is None else np.asarray(seeds, dtype=np.int64)
    return GeometricContext(centres, torch.as_tensor(seeds, device=device))


def waypoint_x(n: int = N_WAYPOINTS) -> np.ndarray:
    return np.linspace(-1.0, 1.0, n)


def mode_profile(x: np.ndarray) -> np.ndarray:
    """The bump both designated modes follow: exp(-((x+0.4)/0.38)^2) + exp(-((x-0.4)/0.38)^2)."""
    return np.exp(-(((x + 0.4) / MODE_WIDTH) ** 2)) + np.exp(-(((x - 0.4) / MODE_WIDTH) ** 2))


def designated_modes(n: int = N_WAYPOINTS, upper_amp: float = MODE_AMPLITUDE,
                     lower_amp: float = MODE_AMPLITUDE) -> tuple[np.ndarray, np.ndarray]:
    """The two valid reference paths, each (N, 2): above and below both obstacles."""
    x = waypoint_x(n)
    b = mode_profile(x)
    upper = np.stack((x, upper_amp * b), axis=1)
    lower = np.stack((x, -lower_amp * b), axis=1)
    return upper, lower


def conditional_mean_path(n: int = N_WAYPOINTS, upper_amp: float = MODE_AMPLITUDE,
                          lower_amp: float = MODE_AMPLITUDE) -> np.ndarray:
    """The squared-loss Bayes estimate for the equal two-mode mixture: the arithmetic mean."""
    upper, lower = designated_modes(n, upper_amp, lower_amp)
    return 0.5 * (upper + lower)


def clearances(waypoints: torch.Tensor, ctx: GeometricContext) -> torch.Tensor:
    """(B, N, K) distance from every waypoint to every obstacle edge (d - RADIUS, no epsilon)."""
    return paths.clearances(waypoints, ctx.centres, RADIUS)


def is_valid(waypoints: torch.Tensor, ctx: GeometricContext) -> torch.Tensor:
    """The single validity rule, shared by every method: (B,) bool. Valid means every waypoint clears
    every obstacle core by at least CLEARANCE; a path with any non-finite coordinate is invalid."""
    return paths.is_valid(clearances(waypoints, ctx), waypoints, CLEARANCE)


def path_metrics(waypoints: torch.Tensor, ctx: GeometricContext,
                 diverged: Optional[torch.Tensor] = None) -> dict[str, torch.Tensor]:
    """Per-context metrics (each (B,)). A diverged run counts as a failure whatever its path."""
    valid = is_valid(waypoints, ctx)
    if diverged is not None:
        valid = valid & ~diverged
    return {
        "success": valid,
        "clearance": clearances(waypoints, ctx).flatten(1).amin(dim=1),
        "smoothness": paths.smoothness(waypoints),
        "diverged": diverged if diverged is not None else torch.zeros_like(valid),
    }


def summarize(per_context: dict[str, torch.Tensor], seeds: torch.Tensor) -> dict:
    """The table row: counts, rates, means over contexts, and the failed seeds."""
    success = per_context["success"].cpu()
    n = int(success.numel())
    k = int(success.sum())
    return {
        "valid": k,
        "n": n,
        "success": k / n,
        "collision_rate": (n - k) / n,
        "smoothness": float(per_context["smoothness"].double().mean()),
        "clearance": float(per_context["clearance"].double().mean()),
        "diverged": int(per_context["diverged"].sum()),
        "failed_seeds": [int(s) for s in seeds.cpu()[~success]],
    }


class ConditionalMean(torch.nn.Module):
    """The analytic proposal: the arithmetic mean of the two designated modes, in state space.

    In every protocol context the mean path is y = 0, so the spline heights are all zero.
    """

    def __init__(self, space: StateSpace):
        super().__init__()
        self.space = space

    def forward(self, context) -> torch.Tensor:
        mean = torch.as_tensor(conditional_mean_path(self.space.n_waypoints), dtype=context.centres.dtype,
                               device=context.centres.device)                       # (N, 2)
        state = self.space.encode(mean[None])                                       # (1, D)
        return state.expand(len(context), -1).clone()

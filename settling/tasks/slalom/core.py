"""The slalom task family: K circular obstacles between start (-1, 0) and goal (1, 0), K = 1..k_max.

Obstacles have random centres and radii. A batch of contexts is padded to the largest K in it (a
``mask`` marks the real obstacles, padding sits far away with radius 0); the obstacles are sorted
by x, so slot j is the j-th obstacle met on the way. Models read the context through
``features()``, 4 numbers per slot: a flat model is built for a fixed number of slots, a set
model for any.

Crowded layouts: a context with K >= ``crowded_from`` obstacles is drawn with the ``crowded_*``
geometry (a wider x range, a smaller spacing and smaller radii), since ten obstacles of the
default sizes do not fit between start and goal. Layouts with fewer obstacles never use it.

A path passes each obstacle above or below: its homotopy class is that K-bit code (bit k = 1:
above obstacle k), up to 2^K classes, some infeasible when obstacles crowd each other.

Every context is built feasible: it is accepted only when the path above all of its obstacles
or the path below all of them (``certificate_paths``, a fixed spline, no optimisation) passes the
validity rule. The validity rule is the paper's: every waypoint clears every obstacle by
``clearance`` (0.02). It is ``is_valid`` below, and every method is scored by it.

Evaluation context seed ``i`` means ``numpy.random.default_rng(i)``; training contexts come from
the training stream (``settling.tasks.base.training_rng``, a spawn key), so the two never
coincide. ``SlalomTask`` (below) bundles the task for the harness; the planner that makes the
demonstrations is ``settling.tasks.slalom.planner``, the data ``settling.tasks.slalom.data``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Sequence

import numpy as np
import torch

from settling.context import BatchedContext
from settling.errors import ConfigError, require
from settling.states import STATE_KINDS, make_state_space
from settling.tasks import paths
from settling.tasks.paths import GOAL, START

PAD_CENTRE = (0.0, 100.0)     # where padded obstacle slots sit (radius 0, masked out)


@dataclass
class SlalomGeometry:
    """The slalom family: how many obstacles, where, how large, and the state space the paths live in."""

    k_max: int = 10                           # the most obstacles a context may have
    n_waypoints: int = 64   # waypoints a path is decoded to
    n_knots: int = 15                         # spline control points (uniform in x), whatever K is
    state: str = "spline"                     # 'spline' or 'waypoints'
    x_range: List[float] = field(default_factory=lambda: [-0.7, 0.7])     # obstacle centre x
    y_range: List[float] = field(default_factory=lambda: [-0.15, 0.15])   # obstacle centre y
    radius_range: List[float] = field(default_factory=lambda: [0.07, 0.13])   # obstacle radii
    min_gap: float = 0.01                     # obstacles never overlap: edge-to-edge distance >= min_gap
    min_dx: float = 0.2                       # consecutive obstacle centres are at least this far apart in x
    certificate_pad: float = 0.08             # the certificate path passes this far beyond the outermost edge
    clearance: float = 0.02                   # validity: every waypoint >= radius + clearance from every centre
    max_tries: int = 1000                     # rejection sampling attempts per context before giving up
    # Layouts with K >= crowded_from use this geometry instead of x_range, min_dx and radius_range.
    crowded_from: int = 7   # K from which layouts use the crowded geometry below
    crowded_x_range: List[float] = field(default_factory=lambda: [-0.78, 0.78])   # crowded layouts: centre x
    crowded_min_dx: float = 0.16   # crowded layouts: spacing in x
    crowded_radius_range: List[float] = field(default_factory=lambda: [0.07, 0.10])   # crowded layouts: radii

    def __post_init__(self):
        check_geometry(self)


def geometry(t, k: int, crowded: bool = False) -> tuple:
    """(x_range, min_dx, radius_range) a layout with k obstacles is drawn with (``crowded``: the crowded
    geometry whatever k is)."""
    if crowded or k >= t.crowded_from:
        return list(t.crowded_x_range), float(t.crowded_min_dx), list(t.crowded_radius_range)
    return list(t.x_range), float(t.min_dx), list(t.radius_range)


def check_geometry(t) -> None:
    require(t.k_max >= 1, "k_max", ">= 1", t.k_max)
    require(t.n_waypoints >= 8, "n_waypoints", ">= 8", t.n_waypoints)
    require(t.n_knots >= 4, "n_knots", ">= 4", t.n_knots)
    require(t.state in STATE_KINDS, "state", f"one of {STATE_KINDS}", t.state)
    for key in ("x_range", "y_range", "radius_range", "crowded_x_range", "crowded_radius_range"):
        require(len(getattr(t, key)) == 2 and getattr(t, key)[0] <= getattr(t, key)[1], key,
                "[low, high] with low <= high", list(getattr(t, key)))
    for key in ("radius_range", "crowded_radius_range"):
        require(getattr(t, key)[0] > 0, key, "positive", list(getattr(t, key)))
    for key in ("x_range", "crowded_x_range"):
        lo, hi = getattr(t, key)
        require(-1 < lo and hi < 1, key, "inside (-1, 1)", [lo, hi])
    for key in ("clearance", "min_dx", "crowded_min_dx", "min_gap", "certificate_pad"):
        require(getattr(t, key) >= 0, key, ">= 0", getattr(t, key))
    require(t.max_tries >= 1, "max_tries", ">= 1", t.max_tries)


def check_k(t, k: int) -> None:
    """K = k obstacles fit the task: 1 <= k <= k_max, and k - 1 spacings fit the x range of their geometry."""
    if not 1 <= k <= t.k_max:
        raise ConfigError(f"number of obstacles K={k} is outside 1..task.k_max={t.k_max}")
    (lo, hi), min_dx, _ = geometry(t, k)
    if (k - 1) * min_dx > hi - lo:
        key = "crowded_" if k >= t.crowded_from else ""
        raise ConfigError(f"K={k} obstacles spaced task.{key}min_dx={min_dx} apart do not fit "
                          f"task.{key}x_range=[{lo}, {hi}]")


def task_space(t):
    """The task's state space: ``t.n_knots`` uniform spline heights, or ``t.n_waypoints`` waypoints; start
    and goal pinned."""
    return make_state_space(t.state, t.n_waypoints, t.n_knots if t.state == "spline" else None, start=START, goal=GOAL)


@dataclass(frozen=True)
class SlalomContext(BatchedContext):
    centres: torch.Tensor                  # (B, K_max, 2), sorted by x; padding at PAD_CENTRE
    radii: torch.Tensor                    # (B, K_max), 0 on padding
    mask: torch.Tensor                     # (B, K_max) float: 1 for a real obstacle, 0 for padding
    seeds: torch.Tensor                    # (B,) int64 context seed (negative: a training context)
    anchor: Optional[torch.Tensor] = None
    reference_length: Optional[torch.Tensor] = None   # (B,) shortest planner demonstration (evaluation sets)

    @property
    def n_obstacles(self) -> torch.Tensor:
        return self.mask.sum(1).to(torch.int64)

    def features(self) -> torch.Tensor:
        """(B, 4 K_max): per slot [x, y, radius, mask], padding zeroed. What every model reads."""
        c = self.centres * self.mask[..., None]
        return torch.cat((c, self.radii[..., None], self.mask[..., None]), dim=-1).flatten(1)

    def expand(self, n: int) -> "SlalomContext":
        """The first context repeated n times (to score several paths in it)."""
        return self[torch.zeros(n, dtype=torch.long)]


def _sample_layout(rng: np.random.Generator, k: int, t, crowded: bool = False) -> tuple[np.ndarray, np.ndarray]:
    # Sorted uniform draws on a range shortened by the required spacing, then spread: spacing >= min_dx.
    x_range, min_dx, radius_range = geometry(t, k, crowded)
    slack = (x_range[1] - x_range[0]) - (k - 1) * min_dx
    cx = x_range[0] + np.sort(rng.uniform(0.0, slack, k)) + min_dx * np.arange(k)
    cy = rng.uniform(*t.y_range, k)
    r = rng.uniform(*radius_range, k)
    return np.stack((cx, cy), 1), r


def _overlaps(centres, radii, min_gap) -> bool:
    d = np.linalg.norm(centres[:, None] - centres[None], axis=-1)
    need = radii[:, None] + radii[None] + min_gap
    np.fill_diagonal(d, np.inf)
    return bool((d < need).any())


def certificate_paths(space, centres: torch.Tensor, radii: torch.Tensor, mask: torch.Tensor, pad: float):
    """(B, 2, N, 2): the path above every obstacle and the path below every obstacle.

    Each holds one height, pad beyond the outermost obstacle edge, at every interior control point
    (the spline), or at every waypoint whose x lies within the obstacles' x span (waypoints).
    """
    top = ((centres[..., 1] + radii) * mask - 1e9 * (1 - mask)).amax(1) + pad     # (B,)
    bot = ((centres[..., 1] - radii) * mask + 1e9 * (1 - mask)).amin(1) - pad
    B = centres.shape[0]
    interior = space.interior().to(centres.dtype)
    if space.fixed_x:
        states = torch.stack((top[:, None] * interior, bot[:, None] * interior), 1)   # (B, 2, D)
        return space.decode(states.reshape(2 * B, -1)).reshape(B, 2, space.n_waypoints, 2)
    x = torch.linspace(-1, 1, space.n_waypoints, dtype=centres.dtype)
    span = ((x > -0.9) & (x < 0.9)).to(centres.dtype)
    paths = []
    for h in (top, bot):
        y = h[:, None] * span
        paths.append(torch.stack((x.expand_as(y), y), -1))
    return torch.stack(paths, 1)


def _build(layouts: list, seeds, t, dtype, device) -> SlalomContext:
    B, K = len(layouts), max(len(r) for _, r in layouts)      # padded to the largest K of the batch
    centres = np.tile(np.asarray(PAD_CENTRE, dtype=np.float64), (B, K, 1))
    radii = np.zeros((B, K))
    mask = np.zeros((B, K))
    for b, (c, r) in enumerate(layouts):
        centres[b, : len(r)] = c
        radii[b, : len(r)] = r
        mask[b, : len(r)] = 1.0
    return SlalomContext(torch.as_tensor(centres, dtype=dtype, device=device),
                         torch.as_tensor(radii, dtype=dtype, device=device),
                         torch.as_tensor(mask, dtype=dtype, device=device),
                         torch.as_tensor(np.asarray(seeds, dtype=np.int64), device=device))


def sample_contexts(rngs: Sequence[np.random.Generator], ks: Sequence[int], seeds, t, *, dtype=torch.float64,
                    device=None, crowded: Optional[Sequence[bool]] = None) -> SlalomContext:
    """One context per (rng, K): rejection-sample non-overlapping obstacles until a certificate is valid
    (``crowded[i]``: context i uses the crowded geometry whatever its K)."""
    space = task_space(t)
    layouts = []
    for i, (rng, k) in enumerate(zip(rngs, ks)):
        check_k(t, int(k))
        for _ in range(t.max_tries):
            c, r = _sample_layout(rng, int(k), t, bool(crowded[i]) if crowded is not None else False)
            if _overlaps(c, r, t.min_gap):
                continue
            one = _build([(c, r)], [0], t, torch.float64, None)
            cert = certificate_paths(space, one.centres, one.radii, one.mask, t.certificate_pad)[0]
            if is_valid(cert, one.expand(2), t.clearance).any():
                break
        else:
            raise ConfigError(f"no feasible slalom layout with K={k} in {t.max_tries} tries: task.radius_range, "
                              f"task.x_range and task.min_gap leave no room; widen x_range or shrink radius_range")
        layouts.append((c, r))
    return _build(layouts, seeds, t, dtype, device)


def make_slalom_contexts(seeds: Sequence[int], k: int, t, *, dtype=torch.float64, device=None) -> SlalomContext:
    """Evaluation contexts: seed i means ``numpy.random.default_rng(i)``, with K obstacles."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ConfigError("the context set is empty: need at least one seed")
    return sample_contexts([np.random.default_rng(s) for s in seeds], [k] * len(seeds), seeds, t,
                           dtype=dtype, device=device)


# --- the one validity rule and the metrics ----------------------------------------------------------
def clearances(waypoints: torch.Tensor, ctx: SlalomContext) -> torch.Tensor:
    """(B, N, K_max) distance from every waypoint to every obstacle edge; +inf on padding."""
    return paths.clearances(waypoints, ctx.centres, ctx.radii, ctx.mask)


def is_valid(waypoints: torch.Tensor, ctx: SlalomContext, clearance: float = 0.02) -> torch.Tensor:
    """(B,) bool: every waypoint clears every real obstacle by ``clearance``, and every coordinate is finite."""
    return paths.is_valid(clearances(waypoints, ctx), waypoints, clearance)


def homotopy_class(waypoints: torch.Tensor, ctx: SlalomContext) -> torch.Tensor:
    """(B,) int64 class code: bit k is 1 when the path passes above obstacle slot k.

    The side is read where the path first crosses the vertical line x = c_k: above when the path's
    height there exceeds c_k's. Padding contributes 0 bits. A path that never crosses x = c_k gets
    code -1 (not a slalom path).
    """
    x, y = waypoints[..., 0], waypoints[..., 1]                          # (B, N)
    code = torch.zeros(x.shape[0], dtype=torch.int64, device=x.device)
    ok = torch.ones(x.shape[0], dtype=torch.bool, device=x.device)
    for k in range(ctx.centres.shape[1]):
        cx, cy = ctx.centres[:, k, 0:1], ctx.centres[:, k, 1]
        cross = (x[:, :-1] <= cx) & (x[:, 1:] > cx)                        # (B, N-1)
        has = cross.any(1)
        j = cross.to(torch.int8).argmax(1)                                 # first crossing
        idx = torch.arange(x.shape[0], device=x.device)
        x0, x1, y0, y1 = x[idx, j], x[idx, j + 1], y[idx, j], y[idx, j + 1]
        w = (cx[:, 0] - x0) / (x1 - x0)
        yk = y0 + w * (y1 - y0)
        real = ctx.mask[:, k] > 0
        code = code + ((yk > cy) & real).to(torch.int64) * (1 << k)
        ok = ok & (has | ~real)
    return torch.where(ok, code, torch.full_like(code, -1))


def class_init_paths(ctx: SlalomContext, codes: torch.Tensor, n_waypoints: int, offset: float) -> torch.Tensor:
    """(B, N, 2) the planner's initialisation for class ``codes`` (B,): the polyline through
    (-1, 0), (c_k,x, c_k,y +- (r_k + offset)) for each real obstacle in x order, and (1, 0)."""
    B, K = ctx.mask.shape
    dt, dev = ctx.centres.dtype, ctx.centres.device
    x = torch.linspace(-1.0, 1.0, n_waypoints, dtype=dt, device=dev)
    bits = ((codes.to(dev)[:, None] >> torch.arange(K, device=dev)) & 1).to(dt)            # (B, K)
    real = ctx.mask > 0
    ty = torch.where(real, ctx.centres[..., 1] + (2 * bits - 1) * (ctx.radii + offset), torch.zeros_like(bits))
    tx = torch.where(real, ctx.centres[..., 0], torch.ones_like(bits))                     # padding sits at the goal
    xs = torch.cat((torch.full((B, 1), -1.0, dtype=dt, device=dev), tx, torch.ones(B, 1, dtype=dt, device=dev)), 1)
    ys = torch.cat((torch.zeros(B, 1, dtype=dt, device=dev), ty, torch.zeros(B, 1, dtype=dt, device=dev)), 1)
    j = torch.searchsorted(xs.contiguous(), x.expand(B, -1).contiguous(), right=True).clamp(1, K + 1)   # segment end
    x0, x1 = xs.gather(1, j - 1), xs.gather(1, j)
    y0, y1 = ys.gather(1, j - 1), ys.gather(1, j)
    w = torch.where(x1 > x0, (x - x0) / (x1 - x0).clamp_min(1e-12), torch.zeros_like(x0))
    return torch.stack((x.expand(B, -1), y0 + w * (y1 - y0)), dim=-1)

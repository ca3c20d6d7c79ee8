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
the training stream of ``settling.data`` (a spawn key), so the two never coincide.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import List, Optional, Sequence

import numpy as np
import torch

from settling.context import BatchedContext
from settling.energies.analytic import ObstacleBarrier, Tension
from settling.energies.base import EnergySum
from settling.errors import require
from settling.operator import settle
from settling.progress import progress as progress_bar
from settling.states import make_state_space
from settling.stats import wilson_interval
from settling.tasks.base import Task

START = (-1.0, 0.0)
GOAL = (1.0, 0.0)
PAD_CENTRE = (0.0, 100.0)     # where padded obstacle slots sit (radius 0, masked out)


@dataclass
class SlalomTaskConfig:
    k_max: int = 10                           # the most obstacles a context may have
    n_waypoints: int = 64
    n_knots: int = 15                         # spline control points (uniform in x), whatever K is
    state: str = "spline"                     # 'spline' or 'waypoints'
    x_range: List[float] = field(default_factory=lambda: [-0.7, 0.7])     # obstacle centre x
    y_range: List[float] = field(default_factory=lambda: [-0.15, 0.15])   # obstacle centre y
    radius_range: List[float] = field(default_factory=lambda: [0.07, 0.13])
    min_gap: float = 0.01                     # obstacles never overlap: edge-to-edge distance >= min_gap
    min_dx: float = 0.2                       # consecutive obstacle centres are at least this far apart in x
    certificate_pad: float = 0.08             # the certificate path passes this far beyond the outermost edge
    clearance: float = 0.02                   # validity: every waypoint >= radius + clearance from every centre
    max_tries: int = 1000                     # rejection sampling attempts per context before giving up
    # Layouts with K >= crowded_from use this geometry instead of x_range, min_dx and radius_range.
    crowded_from: int = 7
    crowded_x_range: List[float] = field(default_factory=lambda: [-0.78, 0.78])
    crowded_min_dx: float = 0.16
    crowded_radius_range: List[float] = field(default_factory=lambda: [0.07, 0.10])


def geometry(t, k: int) -> tuple:
    """(x_range, min_dx, radius_range) a layout with k obstacles is drawn with."""
    if k >= t.crowded_from:
        return list(t.crowded_x_range), float(t.crowded_min_dx), list(t.crowded_radius_range)
    return list(t.x_range), float(t.min_dx), list(t.radius_range)


def n_knots(t) -> int:
    """The spline's control points."""
    return int(t.n_knots)


def check_task_config(t) -> None:
    require(t.k_max >= 1, "slalom.task.k_max", ">= 1", t.k_max)
    require(t.n_waypoints >= 8, "slalom.task.n_waypoints", ">= 8", t.n_waypoints)
    require(t.n_knots >= 4, "slalom.task.n_knots", ">= 4", t.n_knots)
    require(t.state in ("spline", "waypoints"), "slalom.task.state", "'spline' or 'waypoints'", t.state)
    for key in ("x_range", "y_range", "radius_range", "crowded_x_range", "crowded_radius_range"):
        lo, hi = getattr(t, key)
        require(lo <= hi, f"slalom.task.{key}", "[low, high] with low <= high", list(getattr(t, key)))
    for key in ("radius_range", "crowded_radius_range"):
        require(getattr(t, key)[0] > 0, f"slalom.task.{key}", "positive", list(getattr(t, key)))
    for key in ("x_range", "crowded_x_range"):
        lo, hi = getattr(t, key)
        require(-1 < lo and hi < 1, f"slalom.task.{key}", "inside (-1, 1)", [lo, hi])
    require(t.clearance >= 0, "slalom.task.clearance", ">= 0", t.clearance)
    require(t.min_dx >= 0, "slalom.task.min_dx", ">= 0", t.min_dx)
    require(t.crowded_min_dx >= 0, "slalom.task.crowded_min_dx", ">= 0", t.crowded_min_dx)


def check_k(t, k: int) -> None:
    """K = k obstacles fit the task: 1 <= k <= k_max, and k - 1 spacings fit the x range of their geometry."""
    if not 1 <= k <= t.k_max:
        raise ValueError(f"number of obstacles K={k} is outside 1..slalom.task.k_max={t.k_max}")
    (lo, hi), min_dx, _ = geometry(t, k)
    if (k - 1) * min_dx > hi - lo:
        key = "crowded_" if k >= t.crowded_from else ""
        raise ValueError(f"K={k} obstacles spaced slalom.task.{key}min_dx={min_dx} apart do not fit "
                         f"slalom.task.{key}x_range=[{lo}, {hi}]")


def task_space(t):
    """The task's state space: ``t.knots`` uniform spline heights, or ``t.n_waypoints`` waypoints."""
    return make_state_space(t.state, t.n_waypoints, n_knots(t) if t.state == "spline" else None)


@dataclass(frozen=True)
class SlalomContext(BatchedContext):
    centres: torch.Tensor                  # (B, K_max, 2), sorted by x; padding at PAD_CENTRE
    radii: torch.Tensor                    # (B, K_max), 0 on padding
    mask: torch.Tensor                     # (B, K_max) float: 1 for a real obstacle, 0 for padding
    seeds: torch.Tensor                    # (B,) int64 context seed (negative: a training context)
    start: tuple = START
    goal: tuple = GOAL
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


def _sample_layout(rng: np.random.Generator, k: int, t) -> tuple[np.ndarray, np.ndarray]:
    # Sorted uniform draws on a range shortened by the required spacing, then spread: spacing >= min_dx.
    x_range, min_dx, radius_range = geometry(t, k)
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
    interior = (~space.pin(START, GOAL).mask).to(centres.dtype)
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
                    device=None) -> SlalomContext:
    """One context per (rng, K): rejection-sample non-overlapping obstacles until a certificate is valid."""
    check_task_config(t)
    space = task_space(t)
    layouts = []
    for rng, k in zip(rngs, ks):
        check_k(t, int(k))
        for _ in range(t.max_tries):
            c, r = _sample_layout(rng, int(k), t)
            if _overlaps(c, r, t.min_gap):
                continue
            one = _build([(c, r)], [0], t, torch.float64, None)
            cert = certificate_paths(space, one.centres, one.radii, one.mask, t.certificate_pad)[0]
            if is_valid(cert, one.expand(2), t.clearance).any():
                break
        else:
            raise ValueError(f"no feasible slalom layout with K={k} in {t.max_tries} tries: the radius_range, "
                             f"x_range and min_gap leave no room; widen x_range or shrink radius_range")
        layouts.append((c, r))
    return _build(layouts, seeds, t, dtype, device)


def make_slalom_contexts(seeds: Sequence[int], k: int, t, *, dtype=torch.float64, device=None) -> SlalomContext:
    """Evaluation contexts: seed i means ``numpy.random.default_rng(i)``, with K obstacles."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise ValueError("the context set is empty: need at least one seed")
    return sample_contexts([np.random.default_rng(s) for s in seeds], [k] * len(seeds), seeds, t,
                           dtype=dtype, device=device)


# --- the one validity rule and the metrics ----------------------------------------------------------
def clearances(waypoints: torch.Tensor, ctx: SlalomContext) -> torch.Tensor:
    """(B, N, K_max) distance from every waypoint to every obstacle edge; +inf on padding."""
    d = torch.linalg.vector_norm(waypoints[:, :, None, :] - ctx.centres[:, None, :, :], dim=-1) - ctx.radii[:, None]
    return torch.where(ctx.mask[:, None] > 0, d, torch.full_like(d, float("inf")))


def is_valid(waypoints: torch.Tensor, ctx: SlalomContext, clearance: float = 0.02) -> torch.Tensor:
    """(B,) bool: every waypoint clears every real obstacle by ``clearance``, and every coordinate is finite."""
    return ((clearances(waypoints, ctx) >= clearance).flatten(1).all(1)
            & torch.isfinite(waypoints).flatten(1).all(1))


def path_length(waypoints: torch.Tensor) -> torch.Tensor:
    """(B,) polyline length."""
    return torch.linalg.vector_norm(torch.diff(waypoints, dim=1), dim=-1).sum(1)


def smoothness(waypoints: torch.Tensor) -> torch.Tensor:
    """(B,) mean squared second difference (the paper's smoothness metric)."""
    d2 = waypoints[:, 2:] - 2.0 * waypoints[:, 1:-1] + waypoints[:, :-2]
    return d2.pow(2).flatten(1).mean(1)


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


# --- the analytic energy and the planner that makes the demonstrations ------------------------------
@dataclass
class PlannerConfig:
    """The analytic energy E = lam_obs * barrier(radius + margin) + lam_len * tension, and how the
    planner settles it from one initialisation per homotopy class."""

    lam_obs: float = 30.0
    lam_len: float = 1.0
    margin: float = 0.05          # the barrier acts out to radius + margin (validity needs radius + 0.02)
    lr: float = 0.006             # stable: the tension's largest curvature is ~130 lam_len on the spline
    steps: int = 400
    clip: Optional[float] = 5.0
    init_offset: float = 0.08     # class initialisations pass each obstacle at radius + init_offset
    chunk: int = 4096             # contexts x classes settled per batch
    # Which classes are settled: the max_classes whose initialisation polyline is shortest (all of them
    # when 2^K <= max_classes), found by an exact k-best dynamic programme over the obstacles, never by
    # listing 2^K classes. A class whose polyline passes through another obstacle is skipped.
    max_classes: int = 16
    # Early stop: every check_every steps, paths whose gradient norm is below stop_tol stop moving.
    check_every: int = 100
    stop_tol: float = 1e-4


def analytic_energy(space, p):
    return EnergySum([ObstacleBarrier(space, p.lam_obs, margin=p.margin), Tension(space, p.lam_len)])


def via_points(ctx: SlalomContext, offset: float) -> torch.Tensor:
    """(B, K, 2 sides, 2): where a class initialisation passes obstacle k, below (side 0) or above (side 1)."""
    side = torch.tensor([-1.0, 1.0], dtype=ctx.centres.dtype, device=ctx.centres.device)
    vy = ctx.centres[..., 1:2] + side * (ctx.radii[..., None] + offset)                  # (B, K, 2)
    return torch.stack((ctx.centres[..., 0:1].expand_as(vy), vy), -1)


def shortest_classes(ctx: SlalomContext, m: int, offset: float) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``m`` homotopy classes of each context whose initialisation polyline (start, one via point
    per obstacle, goal) is shortest: (codes (B, m), polyline lengths (B, m), inf where a context has
    fewer usable classes). Every context must have the same number of obstacles.

    Exact k-best Viterbi: the cost to come depends only on the side of the last obstacle, so the m
    best prefixes ending on each side at obstacle k contain every prefix of the m best paths.
    O(K m) per context, whatever 2^K is. A via point inside another obstacle makes its class unusable.
    """
    k_all = ctx.n_obstacles
    if len(k_all) and bool((k_all != k_all[0]).any()):
        raise ValueError("shortest_classes needs contexts with one number of obstacles; group them by K first")
    B = len(ctx)
    K = int(k_all[0]) if B else 0
    dt, dev = ctx.centres.dtype, ctx.centres.device
    via = via_points(ctx, offset)[:, :K]                                                 # (B, K, 2, 2)
    inside = (torch.linalg.vector_norm(via[:, :, :, None, :] - ctx.centres[:, None, None, :K], dim=-1)
              < ctx.radii[:, None, None, :K])                                            # (B, K, 2, K)
    own = torch.eye(K, dtype=torch.bool, device=dev)[:, None, :]                           # a via point vs its own obstacle
    blocked = (inside & ~own).any(-1)                                                    # (B, K, 2)
    start = torch.tensor(START, dtype=dt, device=dev).expand(B, 1, 2)
    cost = torch.zeros(B, 1, dtype=dt, device=dev)
    code = torch.zeros(B, 1, dtype=torch.long, device=dev)
    last = start
    for k in range(K):
        parts_cost, parts_code, parts_last = [], [], []
        for side in (0, 1):
            p = via[:, k, side]                                                          # (B, 2)
            c = cost + torch.linalg.vector_norm(p[:, None] - last, dim=-1)               # (B, S)
            c = torch.where(blocked[:, k, side, None], torch.full_like(c, float("inf")), c)
            n = min(m, c.shape[1])
            c, j = torch.topk(c, n, dim=1, largest=False)                                # ties: lowest index first
            parts_cost.append(c)
            parts_code.append(code.gather(1, j) + side * (1 << k))
            parts_last.append(p[:, None].expand(B, n, 2))
        cost, code, last = torch.cat(parts_cost, 1), torch.cat(parts_code, 1), torch.cat(parts_last, 1)
    goal = torch.tensor(GOAL, dtype=dt, device=dev)
    cost = cost + torch.linalg.vector_norm(goal - last, dim=-1)
    n = min(m, cost.shape[1])
    cost, j = torch.topk(cost, n, dim=1, largest=False)
    return code.gather(1, j), cost


def planner_classes(ctx: SlalomContext, p) -> tuple[torch.Tensor, torch.Tensor]:
    """(context index (M,), class code (M,)): the classes ``plan_demonstrations`` settles."""
    idx, codes = [], []
    k_all = ctx.n_obstacles
    for k in sorted(set(k_all.tolist())):
        group = torch.nonzero(k_all == k).flatten()
        code, length = shortest_classes(ctx[group], p.max_classes, p.init_offset)
        ok = torch.isfinite(length)
        idx.append(group[:, None].expand_as(code)[ok])
        codes.append(code[ok])
    idx, codes = torch.cat(idx), torch.cat(codes)
    order = torch.argsort(idx * (1 << 20) + codes)            # context-major, class codes ascending
    return idx[order], codes[order]


def settle_early_stop(s0, ctx, energy, p, pin):
    """``settle`` for ``p.steps`` steps, in rounds of ``p.check_every``: after each round the paths whose
    gradient norm fell below ``p.stop_tol`` stop; the rest go on. Returns (states, diverged, steps run per path)."""
    s, diverged = s0.clone(), torch.zeros(len(s0), dtype=torch.bool)
    ran = torch.zeros(len(s0), dtype=torch.long)
    active = torch.arange(len(s0))
    done = 0
    while done < p.steps and len(active):
        n = min(p.check_every, p.steps - done)
        out, stats = settle(s[active], ctx[active], energy, steps=n, lr=p.lr, clip=p.clip, pin=pin)
        s[active] = out
        diverged[active] |= stats.diverged.cpu()
        ran[active] += n
        done += n
        active = active[(stats.final_grad_norm.cpu() >= p.stop_tol) & ~stats.diverged.cpu()]
    return s, diverged, ran


def plan_demonstrations(ctx: SlalomContext, t, p, *, progress: bool = False) -> dict:
    """Settle the analytic energy from the initialisation of each class of ``planner_classes`` of every
    context, and keep each result that is valid and still in the class it started in (so kept classes
    are distinct). Returns flat tensors over the kept demonstrations:
    ``states`` (M, D), ``context`` (M,) index into ``ctx``, ``code`` (M,), ``length`` (M,), plus
    ``n_demos`` (B,), ``shortest`` (B,) (inf where no class survived), ``classes_tried`` and
    ``steps_run`` (the settling steps the early stop left)."""
    space = task_space(t).to(ctx.centres.device)
    energy = analytic_energy(space, p)
    pin = space.pin(START, GOAL)
    idx, code = planner_classes(ctx, p)
    out = {"states": [], "context": [], "code": [], "length": []}
    chunks = range(0, len(idx), p.chunk)
    if progress:
        chunks = progress_bar(chunks, desc="planner", leave=False)
    steps_run = 0
    for i in chunks:
        ci, cc = idx[i:i + p.chunk], code[i:i + p.chunk]
        sub = ctx[ci.to(ctx.centres.device)]
        s0 = space.encode(class_init_paths(sub, cc, t.n_waypoints, p.init_offset))
        s, diverged, ran = settle_early_stop(s0, sub, energy, p, pin)
        steps_run += int(ran.sum())
        wp = space.decode(s)
        keep = (is_valid(wp, sub, t.clearance) & (homotopy_class(wp, sub).cpu() == cc) & ~diverged).cpu()
        out["states"].append(s[keep].cpu())
        out["context"].append(ci[keep])
        out["code"].append(cc[keep])
        out["length"].append(path_length(wp)[keep].cpu())
    out = {key: torch.cat(v) for key, v in out.items()}
    B = len(ctx)
    out["n_demos"] = torch.bincount(out["context"], minlength=B)
    shortest = torch.full((B,), float("inf"), dtype=torch.float64)
    out["shortest"] = shortest.scatter_reduce(0, out["context"], out["length"].double(), reduce="amin")
    out["classes_tried"] = int(len(idx))
    out["steps_run"] = steps_run
    return out


# --- the task, for the harness -------------------------------------------------------------------------
def _quantiles(x: torch.Tensor, qs=(50, 90)) -> dict:
    x = x[torch.isfinite(x)].double().numpy()
    if x.size == 0:
        return {f"p{q}": None for q in qs}
    return {f"p{q}": float(np.percentile(x, q)) for q in qs}


class SlalomTask(Task):
    """The slalom family on its config ``t``; ``planner`` defines the analytic energy.

    ``score`` needs the contexts' ``reference_length`` (the shortest planner demonstration) for
    the length ratio; evaluation sets carry it.
    """

    name = "slalom"

    def __init__(self, t: SlalomTaskConfig, planner: PlannerConfig):
        check_task_config(t)
        self.t, self.planner = t, planner
        self.space = task_space(t)

    def contexts(self, seeds, k: int) -> SlalomContext:
        return make_slalom_contexts(seeds, k, self.t)

    def score(self, output, contexts) -> dict:
        wp = output.paths
        valid = is_valid(wp, contexts, self.t.clearance) & ~output.diverged
        ref = contexts.reference_length
        ratio = path_length(wp) / ref.to(wp) if ref is not None else torch.full_like(wp[:, 0, 0], float("nan"))
        return {"valid": valid, "diverged": output.diverged, "length_ratio": ratio, "smoothness": smoothness(wp),
                "code": homotopy_class(wp, contexts)}

    def summarise(self, per_context: dict, contexts) -> dict:
        v = per_context["valid"]
        n, k = int(v.numel()), int(v.sum())
        lo, hi = wilson_interval(k, n)
        ratio = per_context["length_ratio"]
        return {"valid": k, "n": n, "validity": k / n, "wilson95": [lo, hi],
                "length_ratio_valid": _quantiles(ratio[v]),
                "length_within_5pct": float((ratio[v] <= 1.05).double().mean()) if k else None,
                "smoothness_valid_mean": float(per_context["smoothness"][v].mean()) if k else None,
                "diverged": int(per_context["diverged"].sum())}

    def analytic_energy(self, op=None):
        return analytic_energy(self.space, self.planner)

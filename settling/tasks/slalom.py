"""The slalom task family: K circular obstacles between start (-1, 0) and goal (1, 0), K = 2..K_max.

Obstacles have random centres and radii. Contexts are padded to ``k_max`` obstacles (a ``mask``
marks the real ones, padding sits far away with radius 0), so one model serves every K; the
obstacles are sorted by x, so slot j is the j-th obstacle met on the way.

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
    k_max: int = 6
    n_waypoints: int = 64
    n_knots: Optional[int] = None             # spline control points; None: 2 k_max + 3
    state: str = "spline"                     # 'spline' or 'waypoints'
    x_range: List[float] = field(default_factory=lambda: [-0.7, 0.7])     # obstacle centre x
    y_range: List[float] = field(default_factory=lambda: [-0.15, 0.15])   # obstacle centre y
    radius_range: List[float] = field(default_factory=lambda: [0.07, 0.13])
    min_gap: float = 0.01                     # obstacles never overlap: edge-to-edge distance >= min_gap
    min_dx: float = 0.2                       # consecutive obstacle centres are at least this far apart in x
    certificate_pad: float = 0.08             # the certificate path passes this far beyond the outermost edge
    clearance: float = 0.02                   # validity: every waypoint >= radius + clearance from every centre
    max_tries: int = 1000                     # rejection sampling attempts per context before giving up


def n_knots(t) -> int:
    """The spline's control points: ``t.n_knots``, or 2 k_max + 3 when unset."""
    return 2 * t.k_max + 3 if t.n_knots is None else int(t.n_knots)


def check_task_config(t) -> None:
    require(t.k_max >= 1, "slalom.task.k_max", ">= 1", t.k_max)
    require(t.n_waypoints >= 8, "slalom.task.n_waypoints", ">= 8", t.n_waypoints)
    require(t.state in ("spline", "waypoints"), "slalom.task.state", "'spline' or 'waypoints'", t.state)
    for key in ("x_range", "y_range", "radius_range"):
        lo, hi = getattr(t, key)
        require(lo <= hi, f"slalom.task.{key}", "[low, high] with low <= high", list(getattr(t, key)))
    require(t.radius_range[0] > 0, "slalom.task.radius_range", "positive", list(t.radius_range))
    require(-1 < t.x_range[0] and t.x_range[1] < 1, "slalom.task.x_range", "inside (-1, 1)", list(t.x_range))
    require(t.clearance >= 0, "slalom.task.clearance", ">= 0", t.clearance)
    require(t.min_dx >= 0 and (t.k_max - 1) * t.min_dx <= t.x_range[1] - t.x_range[0], "slalom.task.min_dx",
            f">= 0 and (k_max - 1) * min_dx <= the x_range width {t.x_range[1] - t.x_range[0]}", t.min_dx)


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
    slack = (t.x_range[1] - t.x_range[0]) - (k - 1) * t.min_dx
    cx = t.x_range[0] + np.sort(rng.uniform(0.0, slack, k)) + t.min_dx * np.arange(k)
    cy = rng.uniform(*t.y_range, k)
    r = rng.uniform(*t.radius_range, k)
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
    B, K = len(layouts), t.k_max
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
        if not 1 <= k <= t.k_max:
            raise ValueError(f"number of obstacles K={k} is outside 1..k_max={t.k_max}")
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


def analytic_energy(space, p):
    return EnergySum([ObstacleBarrier(space, p.lam_obs, margin=p.margin), Tension(space, p.lam_len)])


def plan_demonstrations(ctx: SlalomContext, t, p, *, progress: bool = False) -> dict:
    """Settle the analytic energy from one initialisation per homotopy class of every context, and
    keep each result that is valid and still in the class it started in (so kept classes are
    distinct). Returns flat tensors over the kept demonstrations:
    ``states`` (M, D), ``context`` (M,) index into ``ctx``, ``code`` (M,), ``length`` (M,), plus
    ``n_demos`` (B,) and ``shortest`` (B,) (inf where no class survived)."""
    space = task_space(t).to(ctx.centres.device)
    energy = analytic_energy(space, p)
    pin = space.pin(START, GOAL)
    k = ctx.n_obstacles
    idx = torch.cat([torch.full((1 << int(kb),), b, dtype=torch.long) for b, kb in enumerate(k.tolist())])
    code = torch.cat([torch.arange(1 << int(kb), dtype=torch.long) for kb in k.tolist()])
    out = {"states": [], "context": [], "code": [], "length": []}
    chunks = range(0, len(idx), p.chunk)
    if progress:
        chunks = progress_bar(chunks, desc="planner", leave=False)
    for i in chunks:
        ci, cc = idx[i:i + p.chunk], code[i:i + p.chunk]
        sub = ctx[ci.to(ctx.centres.device)]
        s0 = space.encode(class_init_paths(sub, cc, t.n_waypoints, p.init_offset))
        s, stats = settle(s0, sub, energy, steps=p.steps, lr=p.lr, clip=p.clip, pin=pin)
        wp = space.decode(s)
        keep = (is_valid(wp, sub, t.clearance) & (homotopy_class(wp, sub).cpu() == cc) & ~stats.diverged).cpu()
        out["states"].append(s[keep].cpu())
        out["context"].append(ci[keep])
        out["code"].append(cc[keep])
        out["length"].append(path_length(wp)[keep].cpu())
    out = {key: torch.cat(v) for key, v in out.items()}
    B = len(ctx)
    out["n_demos"] = torch.bincount(out["context"], minlength=B)
    shortest = torch.full((B,), float("inf"), dtype=torch.float64)
    out["shortest"] = shortest.scatter_reduce(0, out["context"], out["length"].double(), reduce="amin")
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

"""The planner that makes slalom's demonstrations: settle the analytic energy from one initialisation per
homotopy class, and keep each result that is valid and still in its class.

It never lists the 2^K classes: ``shortest_classes`` finds the ``max_classes`` classes whose
initialisation polyline is shortest by an exact k-best dynamic programme over the obstacles.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import torch

from settling.energies.analytic import ObstacleBarrier, Tension
from settling.energies.base import EnergySum
from settling.errors import require
from settling.operator import OperatorConfig, settle
from settling.progress import progress as progress_bar
from settling.tasks.paths import GOAL, START, path_length
from settling.tasks.slalom.core import SlalomContext, class_init_paths, homotopy_class, is_valid, task_space


@dataclass
class EnergyConfig:
    """The analytic energy E = lam_obs * barrier(radius + margin) + lam_len * tension."""

    lam_obs: float = 30.0   # weight of the obstacle barrier
    lam_len: float = 1.0   # weight of the tension (the smooth stand-in for length)
    margin: float = 0.05          # the barrier acts out to radius + margin (validity needs radius + 0.02)

    def __post_init__(self):
        for key in ("lam_obs", "lam_len", "margin"):
            require(getattr(self, key) >= 0, key, ">= 0", getattr(self, key))


def _planner_operator() -> OperatorConfig:
    # stable: the tension's largest curvature is ~130 lam_len on the spline, so lr 0.006 is below 2 / L. Every
    # 100 steps, the paths whose gradient norm is below 1e-4 stop; the rest go on, up to 400.
    return OperatorConfig(steps=400, lr=0.006, sigma=0.0, clip=5.0, lam_anchor=0.0, stop_tol=1e-4, check_every=100)


@dataclass
class PlannerConfig:
    """How the planner settles the analytic energy from one initialisation per homotopy class."""

    operator: OperatorConfig = field(default_factory=_planner_operator)   # steps, lr, clip, the stopping rule
    init_offset: float = 0.08     # class initialisations pass each obstacle at radius + init_offset
    chunk: int = 4096             # contexts x classes settled per batch
    # Which classes are settled: the max_classes whose initialisation polyline is shortest (all of them
    # when 2^K <= max_classes), found by an exact k-best dynamic programme over the obstacles, never by
    # listing 2^K classes. A class whose polyline passes through another obstacle is skipped.
    max_classes: int = 16   # classes settled per training context (the shortest ones)

    def __post_init__(self):
        for key in ("chunk", "max_classes"):
            require(getattr(self, key) >= 1, key, ">= 1", getattr(self, key))
        require(self.init_offset > 0, "init_offset", "> 0", self.init_offset)


def analytic_energy(space, e: EnergyConfig):
    return EnergySum([ObstacleBarrier(space, e.lam_obs, margin=e.margin), Tension(space, e.lam_len)])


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


def plan_demonstrations(ctx: SlalomContext, t, e: EnergyConfig, p: PlannerConfig, *, progress: bool = False) -> dict:
    """Settle the analytic energy from the initialisation of each class of ``planner_classes`` of every
    context, and keep each result that is valid and still in the class it started in (so kept classes
    are distinct). Returns flat tensors over the kept demonstrations:
    ``states`` (M, D), ``context`` (M,) index into ``ctx``, ``code`` (M,), ``length`` (M,), plus
    ``n_demos`` (B,), ``shortest`` (B,) (inf where no class survived), ``classes_tried`` and
    ``steps_run`` (the settling steps the early stop left)."""
    space = task_space(t).to(ctx.centres.device)
    energy = analytic_energy(space, e)
    pin = space.pin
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
        op = p.operator
        s, stats = settle(s0, sub, energy, steps=op.steps, lr=op.lr, clip=op.clip, pin=pin, grad=op.grad,
                          stop_tol=op.stop_tol, check_every=op.check_every)
        diverged = stats.diverged
        steps_run += int(stats.steps_used.sum())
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

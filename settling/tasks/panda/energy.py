"""The Panda task's batched context, its state, and its analytic path energy.

The state is the path's deviation from the straight joint-space line: a path has W waypoints q_0 .. q_{W-1}
(7 joint angles each) with q_0 the start and q_{W-1} the goal, and the state is the W - 2 free waypoints minus
the straight line's, flattened to (B, (W - 2) * 7). The straight line is the state 0; the pinned ends are not in
the state at all, so every model of the state is one of a fixed-size vector whatever the problem.

The energy of a path:

    E = collision / n * sum_{u, sphere, primitive} max(0, margin - (d(c_us, primitive) - r_s))^2
      + smooth * (W - 1) * sum_w |q_{w+1} - q_w|^2
      + limits * sum_{w, j} (max(0, q_wj - upper_j) + max(0, lower_j - q_wj))^2

with u running over the path's interior configurations at n = ``substeps`` per segment (the waypoints and
n - 1 configurations evenly between each pair: the judge checks the whole path, not its waypoints alone, and a
segment can pass through a thin shelf whose two ends are free; ``ends`` cuts the first and last segment finer,
each configuration then weighted by 1 / its segment's n, ``densify``), c_us the centre of sphere s of the arm's sphere
model at q_u (``kinematics.SphereArm``) and d the
signed distance to each of the scene's boxes and cylinders. ``margin`` exceeds the 2 cm by which the
sphere model can under-cover the meshes (measured, and tested). The judge never reads this energy. With
``goal_allowance`` a pair's margin is at most the goal's own clearance of that pair, by the judge's goal rule
(``goal_rule``): for a hand or finger sphere on the last segment only (or, 'path', every pair): a grasp's fingers
sit near the target at the goal, and the full margin would push the last waypoints off the way in.

Only the (sphere, primitive) pairs within the margin contribute, and most are far: ``near_pairs`` finds them
without a graph and recomputes only those with one (exactly the same energy and gradient, about 10x faster
than every pair through autograd), and a broad phase of the links' bounding spheres finds them.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import torch

from settling.context import BatchedContext
from settling.energies.base import Energy, split_terms
from settling.tasks.joints import JointPathContext
from settling.tasks.panda.kinematics import (SphereArm, box_cylinder_distance, primitive_tensors, real_pair_distance,
                                            signed_distance)
from settling.tasks.panda.problems import ARM, FAMILIES

TOKEN = 14     # a primitive's token: position 3, half sizes 3, the first two columns of its rotation 6, is_box, mask


@dataclass(frozen=True)
class PandaContext(JointPathContext, BatchedContext):
    """B problems as tensors: ``seeds`` the problems' indices in their task's list (what names them), start and
    goal (B, 7), the family's index, and the scenes' primitives padded to the largest scene."""

    seeds: torch.Tensor
    start: torch.Tensor
    goal: torch.Tensor
    position: torch.Tensor           # (B, P, 3)
    rotation: torch.Tensor           # (B, P, 3, 3)
    half: torch.Tensor               # (B, P, 3) a box's half sides; a cylinder's (radius, radius, half height)
    is_box: torch.Tensor             # (B, P) bool
    real: torch.Tensor               # (B, P) bool: False for padding
    family: torch.Tensor             # (B,) int64 index into problems.FAMILIES
    waypoints: int = 16              # W, the start and the goal included
    split: str = "test"              # which of the task's problem lists ``seeds`` index ('test' or 'train')
    anchor: Optional[torch.Tensor] = None

    @staticmethod
    def of(problems: Sequence, *, waypoints: int = 16, seeds=None, dtype=torch.float64,
           pad: Optional[int] = None, split: str = "test") -> "PandaContext":
        pad = max(len(p.obstacles) for p in problems) if pad is None else pad
        prims = [primitive_tensors(p.obstacles, pad, dtype) for p in problems]
        stack = {k: torch.stack([t[k] for t in prims]) for k in prims[0]}
        seeds = torch.arange(len(problems)) if seeds is None else torch.as_tensor(seeds, dtype=torch.int64)
        return PandaContext(seeds, torch.tensor([p.start for p in problems], dtype=dtype),
                            torch.tensor([p.goal for p in problems], dtype=dtype), **stack,
                            family=torch.tensor([FAMILIES.index(p.family) for p in problems]), waypoints=int(waypoints),
                            split=split)

    def features(self) -> torch.Tensor:
        """(B, 14 + 14 P): the start and the goal, then one token per primitive (``TOKEN`` numbers, the mask last;
        padding all zero)."""
        B, P = self.real.shape
        m = self.real.to(self.start.dtype)[..., None]
        tok = torch.cat((self.position, self.half, self.rotation[..., :, 0], self.rotation[..., :, 1],
                         self.is_box.to(self.start.dtype)[..., None], torch.ones_like(m)), -1) * m
        return torch.cat((self.start, self.goal, tok.reshape(B, P * TOKEN)), 1)


def primitives_from_features(feats: torch.Tensor) -> dict:
    """The inverse of the tokens of ``PandaContext.features``: position, rotation, half, is_box, real."""
    B = feats.shape[0]
    o = feats[:, 2 * ARM:].reshape(B, -1, TOKEN)
    a, b = o[..., 6:9], o[..., 9:12]
    real = o[..., 13] > 0
    rot = torch.stack((a, b, torch.linalg.cross(a, b)), -1)
    eye = torch.eye(3, dtype=feats.dtype, device=feats.device)
    rot = torch.where(real[..., None, None], rot, eye)
    return {"position": torch.where(real[..., None], o[..., :3], torch.full_like(o[..., :3], 100.0)),
            "rotation": rot, "half": torch.where(real[..., None], o[..., 3:6], torch.ones_like(o[..., 3:6])),
            "is_box": o[..., 12] > 0.5, "real": real}


def near_pairs(centres: torch.Tensor, arm: SphereArm, prims: dict, cutoff: float):
    """The (sphere, primitive) pairs whose clearance d - r is below ``cutoff``, and that clearance, with the
    gradient through ``centres`` (B, M, S, 3) of ``arm``'s spheres. Returns (row (A,), configuration (A,), sphere
    (A,), primitive (A,), clearance (A,)). Found without a graph in float32 (with 1 mm to spare): first each link's bounding sphere
    against every primitive, then the spheres of the links that came near; then recomputed for those pairs alone
    in the centres' dtype. Pairs are gathered by one flat index each (``rows``): the same numbers as indexing by
    (row, primitive), several times faster."""
    B, M, S, _ = centres.shape
    P = prims["position"].shape[1]
    pad = cutoff + 1e-3
    with torch.no_grad():
        screen = {k: (v.float() if v.is_floating_point() else v) for k, v in prims.items()}
        c32 = centres.detach().float()
        links = torch.einsum("ls,bmsc->bmlc", arm.link_mean.float(), c32)                 # (B, M, L, 3)
        L = links.shape[2]
        d = real_pair_distance(links.reshape(B, M * L, 3), screen["position"], screen["rotation"], screen["half"],
                               screen["is_box"], prims["real"]).reshape(B, M, L, -1) - arm.link_radius.float()[:, None]
        b, m, link, p = (d < pad).nonzero(as_tuple=True)                                # padding: +inf
        k = arm.link_spheres[link]                                                       # (C, n) candidate spheres
        at, col = (k >= 0).nonzero(as_tuple=True)
        b, m, p, k = b[at], m[at], p[at], k[at, col]
        point, pair = (b * M + m) * S + k, b * P + p
        dk = box_cylinder_distance(*rows(c32, point, screen, pair)) - arm.radii.float()[k]
        near = torch.nonzero(dk < pad).flatten()
        b, m, k, p, point, pair = (t.index_select(0, near) for t in (b, m, k, p, point, pair))
    dist = box_cylinder_distance(*rows(centres, point, prims, pair))
    return b, m, k, p, dist - arm.radii[k].to(dist)


def rows(points: torch.Tensor, point: torch.Tensor, prims: dict, pair: torch.Tensor) -> tuple:
    """The arguments of ``box_cylinder_distance`` for pairs given by flat indices: ``point`` into points (..., 3)
    and ``pair`` into the primitives' (B, P) leading dimensions."""
    def take(t):
        return t.reshape(-1, *t.shape[2:]).index_select(0, pair)
    return (points.reshape(-1, 3).index_select(0, point), take(prims["position"]), take(prims["rotation"]),
            take(prims["half"]), take(prims["is_box"]))


def _cut(a: torch.Tensor, b: torch.Tensor, n: int) -> torch.Tensor:
    """(B, S n, 7): each segment a_s -> b_s (a, b: (B, S, 7)) at n even configurations, a_s first, b_s left out."""
    t = torch.arange(n, dtype=a.dtype, device=a.device) / n
    return (a[:, :, None] + t[:, None] * (b - a)[:, :, None]).flatten(1, 2)


def densify(q: torch.Tensor, substeps: int, ends: int = 0) -> Tuple[torch.Tensor, torch.Tensor]:
    """The path q (B, W, 7) with n - 1 configurations inserted evenly in each segment (n = ``substeps``, and n =
    ``ends`` in the first and the last segment when ``ends`` > 0), and each configuration's weight (M,): 1 / n of
    its segment, so that a sum over the configurations weighs every segment alike however finely it is cut.
    Returns ((B, M, 7), (M,)). The end segments leave a grasp or arrive at one, next to the object the fingers
    hold, where a coarse cut misses the contacts the judge finds."""
    W = q.shape[1]
    counts = [int(substeps)] * (W - 1)
    if ends > 0 and W > 2:
        counts[0] = counts[-1] = int(ends)
    if len(set(counts)) == 1:
        inner = _cut(q[:, :-1], q[:, 1:], counts[0])
    else:
        inner = torch.cat((_cut(q[:, :1], q[:, 1:2], counts[0]), _cut(q[:, 1:-2], q[:, 2:-1], counts[1]),
                           _cut(q[:, -2:-1], q[:, -1:], counts[-1])), 1)
    w = torch.cat([torch.full((c,), 1.0 / c, dtype=q.dtype, device=q.device) for c in counts]
                  + [torch.ones(1, dtype=q.dtype, device=q.device)])
    return torch.cat((inner, q[:, -1:]), 1), w


def path_pairs(q: torch.Tensor, arm: SphereArm, prims: dict, cutoff: float, substeps: int, ends: int = 0,
               *, last: bool = False):
    """The (sphere, primitive) pairs within ``cutoff`` over the path's interior configurations (``densify``):
    (row (A,), sphere (A,), primitive (A,), clearance (A,), weight (A,): 1 / the count of the pair's segment), and
    with ``last`` a sixth, (A,) bool: the pair's configuration lies on the path's last segment (into the goal)."""
    dense, weight = densify(q, substeps, ends)
    row, at, sphere, prim, clear = near_pairs(arm.centres(dense[:, 1:-1]), arm, prims, cutoff)
    out = (row, sphere, prim, clear, weight[1:-1][at].to(clear))
    if not last:
        return out
    W = q.shape[1]
    n_last = int(ends) if ends > 0 and W > 2 else int(substeps)     # the last segment's configurations, W - 2 first
    return (*out, at >= dense.shape[1] - 2 - n_last)


def goal_allowed(arm: SphereArm, sphere: torch.Tensor, on_last: torch.Tensor, rule: str) -> torch.Tensor:
    """(A,) bool: which pairs may use the goal's own clearance, by the judge's goal rule: 'last_segment', a hand or
    finger sphere on the last segment; 'path', every pair."""
    if rule == "path":
        return torch.ones_like(on_last)
    return arm.hand_spheres.to(sphere.device)[sphere] & on_last


def goal_clearance(q: torch.Tensor, arm: SphereArm, prims: dict, row, sphere, prim) -> torch.Tensor:
    """(A,) each pair's clearance at the path's goal q[:, -1] (sphere ``sphere`` against primitive ``prim`` of
    context ``row``): the goal's own contacts, which the judge allows."""
    goal = arm.centres(q[:, -1])                                                           # (B, S, 3)
    return box_cylinder_distance(goal[row, sphere], prims["position"][row, prim], prims["rotation"][row, prim],
                                 prims["half"][row, prim], prims["is_box"][row, prim]) - arm.radii[sphere]


def time_steps(W: int, spacing: float) -> torch.Tensor:
    """(W - 1,) the waypoints' time steps on [0, 1]: even for ``spacing`` 0, and blended towards the cosine grid
    (1 - cos(pi i / (W - 1))) / 2, dense at both ends, with weight ``spacing``. The smoothness sum |dq|^2 / dt
    is least where each step's length follows its dt, so the path's waypoints gather where it starts and ends."""
    i = torch.arange(W, dtype=torch.float64) / (W - 1)
    t = (1 - spacing) * i + spacing * (1 - torch.cos(torch.pi * i)) / 2
    return torch.diff(t)


class PathEnergy(Energy):
    """The analytic energy above of a state in a ``PandaContext``."""

    def __init__(self, arm: SphereArm, lower, upper, *, margin: float = 0.03, collision: float = 100.0,
                 smooth: float = 1.0, limits: float = 100.0, substeps: int = 1, ends: int = 0,
                 goal_allowance: bool = False, spacing: float = 0.0, goal_rule: str = "last_segment"):
        super().__init__()
        if not 0.0 <= spacing < 1.0:
            raise ValueError(f"spacing must be in [0, 1), got {spacing!r}")
        if goal_rule not in ("last_segment", "path"):
            raise ValueError(f"goal_rule must be 'last_segment' or 'path', got {goal_rule!r}")
        self.spacing, self.goal_rule = float(spacing), goal_rule
        self.goal_allowance = bool(goal_allowance)
        self.arm = arm
        self.register_buffer("lower", torch.as_tensor(lower, dtype=arm.dtype))
        self.register_buffer("upper", torch.as_tensor(upper, dtype=arm.dtype))
        self.margin, self.collision, self.smooth, self.limits = float(margin), float(collision), float(smooth), float(limits)
        self.substeps, self.ends = int(substeps), int(ends)

    @staticmethod
    def prims(ctx) -> dict:
        return {k: getattr(ctx, k) for k in ("position", "rotation", "half", "is_box", "real")}

    def clearance(self, q: torch.Tensor, ctx) -> torch.Tensor:
        """(B, W, S, P): each sphere's clearance from each primitive (padding: +inf); every pair (a diagnostic)."""
        d = signed_distance(self.arm.centres(q), ctx.position, ctx.rotation, ctx.half, ctx.is_box)
        d = d - self.arm.radii[:, None]
        return torch.where(ctx.real[:, None, None], d, torch.full_like(d, float("inf")))

    def collision_term(self, q: torch.Tensor, ctx) -> torch.Tensor:
        """(B,) the sum of squared hinges of every pair within the margin, over the path's interior configurations
        at ``substeps`` per segment (``ends`` in the first and last), each weighted 1 / its segment's count."""
        row, hinge = self.hinges(q, ctx)
        return torch.zeros(q.shape[0], dtype=hinge.dtype, device=hinge.device).index_add(0, row, hinge)

    def max_term(self, state, ctx) -> torch.Tensor:
        """(B,) the collision term's largest single (weighted) hinge, times ``collision``: the path's worst pair,
        0 where every pair clears the margin (``select: [max_term]``)."""
        q = ctx.path(state)
        row, hinge = self.hinges(q, ctx)
        worst = torch.zeros(q.shape[0], dtype=hinge.dtype, device=hinge.device).scatter_reduce(0, row, hinge, "amax")
        return (self.collision * worst).to(state.dtype)

    def hinges(self, q: torch.Tensor, ctx) -> Tuple[torch.Tensor, torch.Tensor]:
        """The collision term's terms of paths q (B, W, 7): (A,) the path of each pair within the margin, and (A,)
        its squared hinge times its configuration's weight."""
        prims = self.prims(ctx)
        row, sphere, prim, clear, weight, on_last = path_pairs(q, self.arm, prims, self.margin, self.substeps,
                                                               self.ends, last=True)
        margin = self.margin
        if self.goal_allowance:       # a pair's margin is at most the goal's own clearance of it (the judge's goal rule)
            at_goal = goal_clearance(q, self.arm, prims, row, sphere, prim).to(clear).clamp(min=0, max=self.margin)
            margin = torch.where(goal_allowed(self.arm, sphere, on_last, self.goal_rule), at_goal,
                                 torch.full_like(at_goal, self.margin))
        return row, (margin - clear).clamp(min=0).pow(2) * weight

    def smooth_and_limits(self, q: torch.Tensor) -> Tuple[torch.Tensor, torch.Tensor]:
        """(B,), (B,): the unweighted smoothness and joint-limit terms of paths q (B, W, 7)."""
        W = q.shape[1]
        if self.spacing == 0:
            smooth = (W - 1) * torch.diff(q, dim=1).pow(2).sum((1, 2))
        else:
            smooth = (torch.diff(q, dim=1).pow(2).sum(2) / time_steps(W, self.spacing).to(q)).sum(1)
        over = ((q - self.upper).clamp(min=0) + (self.lower - q).clamp(min=0)).pow(2).sum((1, 2))
        return smooth, over

    def forward(self, state, ctx):
        q = ctx.path(state)
        smooth, over = self.smooth_and_limits(q)
        return (self.collision * self.collision_term(q, ctx) + self.smooth * smooth + self.limits * over).to(state.dtype)

    def part_energy(self, state, ctx, part: str) -> torch.Tensor:
        """The weighted collision term ('constraint') or the smoothness and limit terms ('quality') alone."""
        q = ctx.path(state)
        if part == "constraint":
            return (self.collision * self.collision_term(q, ctx)).to(state.dtype)
        smooth, over = self.smooth_and_limits(q)
        return (self.smooth * smooth + self.limits * over).to(state.dtype)

    def nearest(self, state, ctx) -> torch.Tensor:
        """(B,) each state's path's smallest sphere clearance from a primitive over the configurations the
        collision term reads, +inf where none comes within the margin (no gradient)."""
        q, row, _, _, clear = self._pairs(state, ctx)
        return torch.full((len(q),), float("inf"), dtype=clear.dtype, device=clear.device).scatter_reduce(
            0, row, clear, reduce="amin")

    def penetration(self, state, ctx, clearance: float = 0.0) -> torch.Tensor:
        """(B,) each state's path's deepest sphere penetration of a primitive over the configurations the
        collision term reads, beyond the goal's own where ``goal_allowance`` (the sphere model's verdict: 0 where it
        predicts the path free; no gradient). With ``clearance`` (m, at most the margin), how far each pair's
        clearance falls short of it instead of 0 (of the goal's own clearance where that is less)."""
        return self.shortfalls(state, ctx, (clearance,))[:, 0]

    def shortfalls(self, state, ctx, clearances) -> torch.Tensor:
        """(B, K): ``penetration`` at each of K clearances, from one evaluation of the pairs."""
        for c in clearances:
            self.check_clearance(c)
        q, row, sphere, prim, clear, on_last = self._pairs(state, ctx, last=True)
        at_goal = torch.full_like(clear, float("inf"))
        if self.goal_allowance:
            with torch.no_grad():
                at_goal = goal_clearance(q, self.arm, self.prims(ctx), row, sphere, prim).to(clear)
                at_goal = torch.where(goal_allowed(self.arm, sphere, on_last, self.goal_rule), at_goal,
                                      torch.full_like(at_goal, float("inf")))
        out = torch.zeros(len(q), len(clearances), dtype=clear.dtype, device=clear.device)
        for k, c in enumerate(clearances):
            depth = (at_goal.clamp(max=c) - clear).clamp(min=0)
            out[:, k] = out[:, k].scatter_reduce(0, row, depth, reduce="amax")
        return out

    def check_clearance(self, clearance: float) -> None:
        """A clearance the pairs can be read at: in [0, margin] (no pair beyond the margin is listed)."""
        if not 0.0 <= clearance <= self.margin:
            raise ValueError(f"clearance must be in [0, margin = {self.margin}] m, got {clearance!r}")

    def _pairs(self, state, ctx, last: bool = False):
        """(q, row, sphere, primitive, clearance) of the pairs the collision term reads, without a graph; with
        ``last``, also which lie on the last segment."""
        q = ctx.path(state.to(ctx.dtype))
        with torch.no_grad():
            row, sphere, prim, clear, _, on_last = path_pairs(q, self.arm, self.prims(ctx), self.margin,
                                                              self.substeps, self.ends, last=True)
        return (q, row, sphere, prim, clear, on_last) if last else (q, row, sphere, prim, clear)

    def terms(self) -> dict:
        """{name: energy} of its parts, each weighted as in the sum, and the total (the alignment by term)."""
        return split_terms(self)


class SphereVerdict:
    """The sphere model's verdict on paths, a grade per path (B,): 0 where it predicts the path free, no sphere
    penetrating a primitive (beyond the goal's own contact, where the energy allows it) at the configurations
    ``energy`` reads and every waypoint within the joint limits, +inf where not. With ``clearance`` c > 0 (m), a
    free path is graded 0 where every sphere also clears every primitive by c (by the goal's own clearance where
    that is less), and 1 where it does not. A multi-start method's ``verdict``: it picks the lowest energy among the
    starts of the best grade, and draws more where none is graded 0. It is the energies' own geometry, not the judge
    (PyBullet's meshes)."""

    def __init__(self, energy: PathEnergy, clearance: float = 0.0):
        energy.check_clearance(clearance)
        self.energy, self.clearance = energy, float(clearance)

    def __call__(self, state: torch.Tensor, ctx) -> torch.Tensor:
        _, over = self.energy.smooth_and_limits(ctx.path(state.to(ctx.dtype)))
        short = self.energy.shortfalls(state, ctx, (0.0, self.clearance) if self.clearance else (0.0,))
        grade = (short[:, -1] > 0).to(short.dtype)                            # 0: clear by the clearance too
        return torch.where((short[:, 0] == 0) & (over == 0), grade, float("inf"))

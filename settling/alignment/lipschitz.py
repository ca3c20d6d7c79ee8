"""The smoothness constant L of Lemma 2, measured: the largest |eigenvalue| of an energy's Hessian at a
state (``local_lipschitz``, exact for small state dimensions), over a whole step (``segment_lipschitz``),
and the points of a step where a ReLU^2 barrier's curvature jumps (``barrier_crossings``)."""
from __future__ import annotations

import torch

from settling.energies.analytic import ObstacleBarrier


def _free_columns(free, D: int, device) -> torch.Tensor:
    """Indices of the coordinates that are free in at least one row (all of them when free is None)."""
    if free is None:
        return torch.arange(D, device=device)
    f = free if free.ndim == 1 else free.bool().any(0)
    return torch.nonzero(f.bool().reshape(-1)).flatten().to(device)


def hessian(energy, state: torch.Tensor, context, *, free: torch.Tensor | None = None) -> torch.Tensor:
    """(B, D, D) Hessian of ``energy`` at each row of ``state``, by one Hessian-vector product per
    free coordinate (autograd double backward; rows are independent, so one product with the basis
    vector e_j in every row gives column j of every row's Hessian). Rows and columns of coordinates
    that are not free are zero, so its nonzero eigenvalues are those of the restricted Hessian."""
    B, D = state.shape
    s = state.detach().requires_grad_(True)
    H = torch.zeros(B, D, D, dtype=state.dtype, device=state.device)
    cols = _free_columns(free, D, state.device)
    with torch.enable_grad():
        (g,) = torch.autograd.grad(energy(s, context).sum(), s, create_graph=True)
        if g.requires_grad:                          # False: the gradient does not depend on s (linear energy)
            V = torch.zeros(len(cols), B, D, dtype=s.dtype, device=s.device)
            V[torch.arange(len(cols)), :, cols] = 1.0
            hv = torch.stack([torch.autograd.grad(g, s, grad_outputs=v, retain_graph=True)[0] for v in V])
            H[:, :, cols] = hv.detach().permute(1, 2, 0)
    if free is not None:
        m = free.to(state.dtype).expand(B, D)
        H = H * m[:, :, None] * m[:, None, :]
    return 0.5 * (H + H.transpose(1, 2))             # exact up to rounding; eigvalsh reads one triangle


def local_lipschitz(energy, state: torch.Tensor, context, *, iters: int = 20, free: torch.Tensor | None = None,
                    seed: int = 0, method: str = "auto", exact_max_dim: int = 64) -> torch.Tensor:
    """(B,) largest |eigenvalue| of the energy's Hessian at each state, restricted to the ``free``
    coordinates.

    ``method='exact'`` builds the Hessian (one Hessian-vector product per free coordinate) and takes
    ``eigvalsh``; ``'power'`` runs ``iters`` steps of power iteration on Hessian-vector products, which
    approaches the eigenvalue from below (a lower bound after finitely many steps); ``'auto'`` is
    exact when at most ``exact_max_dim`` coordinates are free, power iteration otherwise."""
    if method not in ("auto", "exact", "power"):
        raise ValueError(f"method must be 'auto', 'exact' or 'power', got {method!r}")
    n_free = int(_free_columns(free, state.shape[1], state.device).numel())
    if method == "exact" or (method == "auto" and n_free <= exact_max_dim):
        H = hessian(energy, state, context, free=free)
        return torch.linalg.eigvalsh(H).abs().amax(1)
    s = state.detach().requires_grad_(True)
    with torch.enable_grad():
        (g,) = torch.autograd.grad(energy(s, context).sum(), s, create_graph=True)
        v = torch.randn(s.shape, generator=torch.Generator().manual_seed(seed), dtype=s.dtype).to(s.device)
        if free is not None:
            v = v * free
        v = v / torch.linalg.vector_norm(v, dim=1, keepdim=True)
        lam = torch.zeros(s.shape[0], dtype=s.dtype, device=s.device)
        for _ in range(iters):
            (hv,) = torch.autograd.grad(g, s, grad_outputs=v, retain_graph=True)
            if free is not None:
                hv = hv * free
            lam = torch.linalg.vector_norm(hv, dim=1)
            v = hv / lam.clamp_min(1e-300).unsqueeze(1)
            v = torch.where(lam.unsqueeze(1) > 0, v, torch.zeros_like(v))
    return lam.detach()


def _repeat_context(context, B: int, T: int):
    """The batch of contexts for T stacked copies of a (B, D) state batch (point-major)."""
    if context is None:
        return None
    return context[torch.arange(B).repeat(T)]


def segment_lipschitz(energy, state: torch.Tensor, step: torch.Tensor, context, *, points: int = 17,
                      free: torch.Tensor | None = None, iters: int = 200, seed: int = 0, method: str = "auto",
                      exact_max_dim: int = 64, per_point: bool = False,
                      extra_t: torch.Tensor | None = None) -> torch.Tensor:
    """(B,) the largest ``local_lipschitz`` over ``points`` evenly spaced points of the segment from
    ``state`` to ``state - step`` (both ends included): the L the descent lemma needs for that step.

    For an energy whose Hessian is continuous this converges to the segment's supremum as ``points``
    grows. For a piecewise-smooth one (a ReLU^2 barrier) it is a lower bound: a curvature jump on a
    stretch shorter than the spacing can be missed. ``extra_t`` (B, M), values in [0, 1] or NaN (none),
    adds per-row points: ``AlignmentRecorder`` puts them on both sides of every point where a
    waypoint crosses a barrier radius (``barrier_crossings``), so that every one-sided limit of the
    Hessian at a jump is sampled. ``per_point=True`` returns all (points [+ M], B) values instead
    (row 0 is the state itself, row ``points - 1`` the end of the step)."""
    if points < 2:
        raise ValueError(f"segment_lipschitz needs at least 2 points (both ends), got {points}")
    B, D = state.shape
    t = torch.linspace(0.0, 1.0, points, dtype=state.dtype, device=state.device)[:, None].expand(points, B)
    if extra_t is not None and extra_t.numel():
        # NaN (no extra point in that row) becomes t = 0, a point already sampled
        t = torch.cat((t, torch.nan_to_num(extra_t.to(t).T, nan=0.0).clamp(0.0, 1.0)))
    T = t.shape[0]
    pts = (state.detach()[None] - t[:, :, None] * step.detach()[None]).reshape(T * B, D)
    f = free if free is None or free.ndim == 1 else free.repeat(T, 1)
    lam = local_lipschitz(energy, pts, _repeat_context(context, B, T), iters=iters, free=f, seed=seed,
                          method=method, exact_max_dim=exact_max_dim)
    lam = lam.reshape(T, B)
    return lam if per_point else lam.amax(0)


def barrier_crossings(barrier, state: torch.Tensor, step: torch.Tensor, context, *, side: float = 1e-6) -> torch.Tensor:
    """(B, 2 M) points t in [0, 1] just before and just after each t where a waypoint of the path
    decoded from ``state - t step`` crosses the radius of an ``ObstacleBarrier`` (NaN: no crossing).

    The barrier's curvature jumps exactly there (relu(r - d)^2 switches on or off), and between two
    crossings it is smooth. The state space is linear, so each waypoint moves on a line and each
    crossing solves a quadratic in t: |a + t b|^2 = r^2 - eps, a = p(0) - c, b = p(1) - p(0)."""
    x0, y0 = barrier.space.decode_xy(state.detach())
    x1, y1 = barrier.space.decode_xy((state - step).detach())
    x0, x1 = x0.expand_as(y0), x1.expand_as(y1)
    roots = []
    for k in range(context.centres.shape[1]):
        r = barrier.radius_of(context, k)
        r2 = r * r if isinstance(r, torch.Tensor) else torch.full_like(y0[:, :1], r * r)
        ax, ay = x0 - context.centres[:, k, 0:1], y0 - context.centres[:, k, 1:2]
        bx, by = x1 - x0, y1 - y0
        A = bx * bx + by * by
        Bh = ax * bx + ay * by                                    # half the linear coefficient
        C = ax * ax + ay * ay + barrier.eps - r2
        disc = Bh * Bh - A * C
        ok = (disc >= 0) & (A > 0)
        q = -(Bh + torch.copysign(disc.clamp_min(0).sqrt(), Bh))  # the stable form of the two roots
        for root in (q / A, C / q):
            roots.append(torch.where(ok & (root > 0) & (root < 1), root, torch.nan))
    t = torch.cat(roots, dim=1)                                    # (B, 2 K N), mostly NaN
    m = int(torch.isfinite(t).sum(1).max()) if t.numel() else 0
    t = torch.nan_to_num(t, nan=float("inf")).sort(dim=1).values[:, :m]   # each row's crossings first
    t = torch.where(torch.isfinite(t), t, torch.nan)
    return torch.cat((t - side, t + side), dim=1)


def find_barriers(energy) -> list:
    """The ``ObstacleBarrier`` terms of ``energy`` (itself, or inside ``EnergySum``s)."""
    if isinstance(energy, ObstacleBarrier):
        return [energy]
    return [b for term in getattr(energy, "terms", []) for b in find_barriers(term)]

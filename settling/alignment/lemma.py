"""Gradient alignment of a learned energy against the analytic one (the paper's Lemma 2, section 5.2).

At every settling step under the learned energy we compare
    g~ : the update direction the operator actually computed (gradient of the learned total energy),
    g  : the gradient of the analytic consistency energy at the same state, same state space,
both with pinned coordinates zeroed, and report
    delta_raw = |g~ - g| / |g|,     delta_cal = |alpha g~ - g| / |g|,     cosine(g~, g),
where alpha > 0 is one least-squares scale per critic (learned energies have an arbitrary scale).

Lemma 2 (inexact consistency descent): if E is L-smooth, |e| <= delta |g| with 0 <= delta < 1, g != 0
and 0 < eta < 2 (1 - delta) / (L (1 + delta)^2), then the step s+ = s - eta (g + e) strictly decreases
E, and its proof gives the amount:

    E(s) - E(s+) >= eta [(1 - delta) - L eta (1 + delta)^2 / 2] |g|^2.

Here the applied step is s - lr c g~ = s - (lr c / alpha) (alpha g~), so the lemma's eta is
lr c / alpha (c: the clip factor) and its g + e is alpha g~. The proof uses the descent lemma on the
segment from s to s+, so L must bound the curvature on that whole segment, not only at s: the
barrier is a ReLU^2, whose Hessian jumps where a waypoint crosses the barrier radius. The recorder
therefore takes L as the largest |eigenvalue| of the analytic energy's Hessian, restricted to the
free coordinates and computed exactly (``eigvalsh``) for small state dimensions, over
``segment_points`` evenly spaced points of the segment (both ends included) plus the points just
before and just after every crossing of a barrier radius (``barrier_crossings``).

Limitation: this is a sampled maximum, so it is a lower bound on the supremum over the segment.
With the crossings sampled, every jump is seen from both sides, and what can be missed is the smooth
variation between samples. On the learned runs of the paper's task, 17 points plus the crossings
came within 1% of a reference of 513 points plus the crossings (33 points: 0.3%) and gave the same
counts; 17 points alone fell up to 5% short and counted 27 steps instead of 25 on one seed. For an
energy with jumps that ``barrier_crossings`` does not know about, only the even samples are taken.
Each point costs one Hessian, so ``AlignmentRecorder.finish`` computes the segment constant only
where it can change a count. ``alignment_report`` also counts the steps whose measured decrease
falls short of the guaranteed amount: with a true bound on L that count is zero.
"""
from __future__ import annotations

import numpy as np
import torch

from settling.alignment.lipschitz import barrier_crossings, find_barriers, local_lipschitz, segment_lipschitz
from settling.energies.base import energy_and_grad


def relative_error(g_learned: torch.Tensor, g: torch.Tensor, alpha: float = 1.0) -> torch.Tensor:
    """(B,) |alpha g~ - g| / |g| (inf where |g| = 0)."""
    return torch.linalg.vector_norm(alpha * g_learned - g, dim=-1) / torch.linalg.vector_norm(g, dim=-1)


def cosine(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    norms = torch.linalg.vector_norm(a, dim=-1) * torch.linalg.vector_norm(b, dim=-1)
    return (a * b).sum(-1) / norms.clamp_min(1e-300)


def fit_scale(g_learned: torch.Tensor, g: torch.Tensor) -> float:
    """alpha = argmin_a sum |a g~ - g|^2 = <g~, g> / |g~|^2 over all rows (may be <= 0: reported)."""
    return float((g_learned * g).sum() / g_learned.pow(2).sum().clamp_min(1e-300))


class AlignmentRecorder:
    """A ``settle`` step hook that records, per step and sample, what the lemma check needs.

    At every step: the analytic energy and gradient, the step the operator applied, ``L_start`` (the constant at
    the state alone, exact Hessian eigenvalues when at most ``exact_max_dim`` coordinates are free)
    and ``L_pointwise`` (the earlier estimate: ``lipschitz_iters`` steps of power iteration at the
    state, kept for comparison).

    ``finish`` adds ``E_plus``, the analytic energy at the state the operator actually moved to (the next
    recorded state, and the final state after the last step: a broken operator shows), and ``L``, the segment
    constant (``segment_lipschitz`` over the step actually taken,
    with the points on both sides of every barrier crossing when ``crossings`` is set and the energy
    has ``ObstacleBarrier`` terms). It is expensive, and only the states where the lemma's conditions
    hold with ``L_start`` can hold with it (L >= L_start), so by default (``segment='candidates'``) it
    is computed there, for the scale alpha that ``alignment_report`` fits with the same ``tol``;
    elsewhere ``L`` holds ``L_start``. ``L_segment_computed`` marks the states where it was computed,
    and the report counts any state that qualifies without it. ``segment='all'`` computes it
    everywhere."""

    def __init__(self, analytic_energy, constraint, free: torch.Tensor, lr: float, *, lipschitz_iters: int = 20,
                 segment_points: int = 17, exact_max_dim: int = 64, segment_iters: int = 200,
                 pointwise: bool = True, crossings: bool = True, segment: str = "candidates", chunk: int = 256):
        if segment not in ("candidates", "all"):
            raise ValueError(f"segment must be 'candidates' or 'all', got {segment!r}")
        self.analytic, self.constraint, self.free, self.lr = analytic_energy, constraint, free, lr
        self.iters, self.points, self.exact_max_dim, self.segment_iters = lipschitz_iters, segment_points, \
            exact_max_dim, segment_iters
        self.pointwise, self.segment, self.chunk = pointwise, segment, chunk
        self.barriers = find_barriers(analytic_energy) if crossings else []
        self.context = None
        keys = ["g_learned", "g", "applied_scale", "E_analytic", "E_constraint", "L_start", "state", "step"]
        self.rows = {k: [] for k in keys + (["L_pointwise"] if pointwise else [])}

    def __call__(self, k, s, g_learned, applied, context):
        e_a, g = energy_and_grad(self.analytic, s, context)
        g = g * self.free
        self.context = context
        self.rows["g_learned"].append(g_learned.detach())
        self.rows["g"].append(g)
        # The clip factor c: applied = c g~ (c = 1 when unclipped).
        gn = torch.linalg.vector_norm(g_learned, dim=1)
        self.rows["applied_scale"].append(torch.linalg.vector_norm(applied, dim=1) / gn.clamp_min(1e-300))
        self.rows["E_analytic"].append(e_a)
        step = self.lr * applied.detach()                          # s+ = s - step, as the operator computes it
        self.rows["state"].append(s.detach().clone())
        self.rows["step"].append(step)
        self.rows["E_constraint"].append(self.constraint(s, context).detach())
        self.rows["L_start"].append(local_lipschitz(self.analytic, s, context, iters=self.segment_iters,
                                                    free=self.free, seed=k, exact_max_dim=self.exact_max_dim))
        if self.pointwise:
            self.rows["L_pointwise"].append(local_lipschitz(self.analytic, s, context, iters=self.iters,
                                                            free=self.free, seed=k, method="power"))

    def finish(self, final_state, context, *, tol: float = 1e-6) -> dict:
        """Stack to (K, B, ...), add the analytic energy after the last step and the segment constant."""
        out = {k: torch.stack(v) for k, v in self.rows.items()}
        e_final = energy_and_grad(self.analytic, final_state, context)[0].detach()
        # E at the state the operator actually moved to: the next recorded state (the final one after the last step)
        out["E_analytic_next"] = out["E_plus"] = torch.cat((out["E_analytic"][1:], e_final[None]))
        out["lr"], out["segment_points"], out["segment_tol"] = self.lr, self.points, tol
        K, B, D = out["state"].shape
        L0 = out["L_start"].flatten()
        if self.segment == "all":
            todo = torch.ones_like(L0, dtype=torch.bool)
        else:
            gl, g = out["g_learned"].flatten(0, 1), out["g"].flatten(0, 1)
            keep = torch.linalg.vector_norm(g, dim=1) > tol
            alpha = fit_scale(gl[keep], g[keep]) if keep.any() else float("nan")
            out["segment_alpha"] = alpha
            if alpha > 0:
                d = relative_error(gl, g, alpha)
                eta = out["applied_scale"].flatten() * self.lr / alpha
                todo = keep & (d < 1) & (eta < 2 * (1 - d) / (L0 * (1 + d) ** 2))
            else:
                todo = torch.zeros_like(keep)
        L = L0.clone()
        idx = torch.nonzero(todo).flatten()
        S, STEP = out["state"].reshape(K * B, D), out["step"].reshape(K * B, D)
        for i in range(0, len(idx), self.chunk):
            rows = idx[i:i + self.chunk]
            b = rows % B                                            # the context of each (step, sample) row
            sub = None if self.context is None else self.context[b]
            free = self.free if self.free.ndim == 1 else self.free[b]
            extra = [barrier_crossings(br, S[rows], STEP[rows], sub) for br in self.barriers]
            lam = segment_lipschitz(self.analytic, S[rows], STEP[rows], sub, points=self.points, free=free,
                                    iters=self.segment_iters, seed=i, exact_max_dim=self.exact_max_dim,
                                    extra_t=torch.cat(extra, dim=1) if extra else None)
            L[rows] = torch.maximum(lam, L0[rows])                  # t = 0 is the state itself
        out["L"] = L.reshape(K, B)
        out["L_segment_computed"] = todo.reshape(K, B)
        return out


def _quantiles(x: torch.Tensor) -> dict:
    x = x[torch.isfinite(x)].double().cpu().numpy()
    if x.size == 0:
        return {"median": None, "p10": None, "p90": None, "n": 0}
    return {"median": float(np.median(x)), "p10": float(np.percentile(x, 10)), "p90": float(np.percentile(x, 90)),
            "n": int(x.size)}


def lemma_counts(keep, d_cal, eta, L, gnorm, e_before, e_after, *, rtol: float = 1e-12) -> dict:
    """Lemma 2 checked per state with the constant ``L``: (B,) bool masks and amounts.

    held: |g| > tol, delta_cal < 1 and 0 < eta < 2 (1 - delta) / (L (1 + delta)^2);
    decreased: E(s+) < E(s); guaranteed: E(s) - E(s+) >= eta [(1 - delta) - L eta (1 + delta)^2 / 2] |g|^2,
    up to ``rtol`` (1 + |E(s)|) of rounding."""
    bound = 2 * (1 - d_cal) / (L * (1 + d_cal) ** 2)
    held = keep & (d_cal < 1) & (eta > 0) & (eta < bound)
    drop = e_before - e_after
    promised = eta * ((1 - d_cal) - L * eta * (1 + d_cal) ** 2 / 2) * gnorm ** 2
    slack = rtol * (1 + e_before.abs())
    return {"bound": bound, "held": held, "decreased": e_after < e_before, "guaranteed": drop >= promised - slack,
            "shortfall": promised - drop}


def alignment_values(rec: dict, alpha: float, *, tol: float = 1e-6) -> dict:
    """The per-state values behind ``alignment_report``'s statistics, for histograms:
    {region: {'delta_raw', 'delta_cal', 'cosine'}} over states with |g| > tol, region 'all_steps',
    'constraint_active' or 'constraint_inactive'."""
    gl, g = rec["g_learned"].flatten(0, 1), rec["g"].flatten(0, 1)                    # (K*B, D)
    keep = torch.linalg.vector_norm(g, dim=1) > tol
    active = rec["E_constraint"].flatten() > 0
    values = {"delta_raw": relative_error(gl, g), "cosine": cosine(gl, g)}
    if alpha > 0:
        values["delta_cal"] = relative_error(gl, g, alpha)
    regions = {"all_steps": keep, "constraint_active": keep & active, "constraint_inactive": keep & ~active}
    return {r: {k: v[m] for k, v in values.items()} for r, m in regions.items()}


def alignment_report(rec: dict, *, tol: float = 1e-6, alpha: float | None = None) -> dict:
    """Every statistic of the issue, over all steps and over steps where the constraint is active.

    ``rec`` is ``AlignmentRecorder.finish``'s record. The lemma counts use ``rec['L']`` (the segment
    constant) and the energy at s+ (``E_plus``, else the next recorded state's). When the record also
    holds ``L_start`` (exact, at the state alone) or ``L_pointwise`` (power iteration at the state
    alone), each block gets ``lemma_pointwise_exact`` / ``lemma_pointwise`` with the same counts under
    that constant, and ``L_ratio`` compares the constants on the delta_cal < 1 states where the
    segment constant was computed."""
    gl, g = rec["g_learned"].flatten(0, 1), rec["g"].flatten(0, 1)                    # (K*B, D)
    gnorm = torch.linalg.vector_norm(g, dim=1)
    keep = gnorm > tol
    if alpha is None:
        alpha = fit_scale(gl[keep], g[keep]) if keep.any() else float("nan")
    active = (rec["E_constraint"].flatten() > 0)
    d_raw = relative_error(gl, g)
    d_cal = relative_error(gl, g, alpha) if alpha > 0 else torch.full_like(d_raw, float("nan"))
    cos = cosine(gl, g)
    lr = rec.get("lr", 1.0)
    eta_applied = rec["applied_scale"].flatten() * lr / alpha if alpha > 0 else torch.full_like(d_raw, float("nan"))
    e0 = rec["E_analytic"].flatten()
    e1 = rec["E_plus"].flatten() if "E_plus" in rec else rec["E_analytic_next"].flatten()
    constants = {"segment": rec["L"].flatten()}
    for name, key in (("pointwise_exact", "L_start"), ("pointwise", "L_pointwise")):
        if key in rec:
            constants[name] = rec[key].flatten()
    checks = {name: lemma_counts(keep, d_cal, eta_applied, L, gnorm, e0, e1) for name, L in constants.items()}
    L, main = constants["segment"], checks["segment"]
    computed = rec["L_segment_computed"].flatten() if "L_segment_computed" in rec else torch.ones_like(keep)

    def frac(x, m):
        return float(x[m].double().mean()) if m.any() else None

    def lemma(c, mask):
        m = mask & keep
        held, dec, gua = c["held"] & mask, c["decreased"], c["guaranteed"]
        lt1 = m & (d_cal < 1)
        return {
            "conditions_held": int(held.sum()),
            # states that qualify although their segment constant was not computed (L = L_start there):
            # 0 unless the report's alpha or tol differ from the ones the recorder screened with
            "held_without_segment_L": int((held & ~computed).sum()),
            "descent_when_held": frac(dec, held),
            "decreased_when_held": int((held & dec).sum()),
            # the proof's amount: E(s) - E(s+) >= eta [(1 - delta) - L eta (1 + delta)^2 / 2] |g|^2
            "guaranteed_decrease_when_held": int((held & gua).sum()),
            "guarantee_shortfall_max": float(c["shortfall"][held].max()) if held.any() else None,
            "conditions_failed": int((m & ~held).sum()),
            "descent_when_failed": frac(dec, m & ~held),
            # delta_cal < 1 alone, whatever the step size: is the step-size condition the binding one?
            "delta_cal_lt_1": int(lt1.sum()),
            "descent_when_delta_cal_lt_1": frac(dec, lt1),
        }

    def block(mask):
        m = mask & keep
        lt1 = m & (d_cal < 1)
        out = {
            "n_states": int(mask.sum()),
            "excluded_fraction": float(1 - m.sum() / mask.sum()) if mask.any() else None,
            "delta_raw": _quantiles(d_raw[m]), "delta_cal": _quantiles(d_cal[m]), "cosine": _quantiles(cos[m]),
            "frac_delta_cal_lt_1": float((d_cal[m] < 1).double().mean()) if m.any() else None,
            # L: the segment constant where it was computed, the constant at s elsewhere
            "L_local": _quantiles(L[m]), "lemma_step_bound": _quantiles(main["bound"][lt1]),
            "applied_step": _quantiles(eta_applied[m]),
            "lemma": lemma(main, mask),
        }
        for name in constants:
            if name != "segment":
                out[f"lemma_{name}"] = lemma(checks[name], mask)
                out[f"L_{name}"] = _quantiles(constants[name][m])
        if "pointwise_exact" in constants:
            ref = constants["pointwise_exact"]
            r = L / ref
            seg = lt1 & computed                  # where the segment constant was computed
            out["L_ratio"] = {
                # the population: delta_cal < 1 states whose segment constant was computed (with the default
                # segment='candidates', those that pass the lemma's conditions with L at s), not every delta_cal < 1 state
                "states": int(seg.sum()), "delta_cal_lt_1_states": int(lt1.sum()),
                # on those states: how much larger the segment constant is than the one at s
                "segment_over_pointwise_exact": _quantiles(r[seg]),
                "segment_over_pointwise_exact_max": float(r[seg].max()) if seg.any() else None,
                "frac_segment_gt_pointwise_exact": frac(L > ref, seg),
                "frac_segment_gt_pointwise_exact_by_1pct": frac(L > 1.01 * ref, seg),
            }
            if "pointwise" in constants:          # on every delta_cal < 1 state: power iteration vs exact
                rp = constants["pointwise"] / ref
                out["L_ratio"]["pointwise_power_over_exact"] = _quantiles(rp[lt1])
                out["L_ratio"]["pointwise_power_over_exact_min"] = float(rp[lt1].min()) if lt1.any() else None
        return out

    return {"alpha": alpha, "tol": tol, "lr": lr, "segment_points": rec.get("segment_points"),
            "all_steps": block(torch.ones_like(keep)),
            "constraint_active": block(active), "constraint_inactive": block(~active)}

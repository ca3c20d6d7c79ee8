"""Gradient alignment of a learned energy against the analytic one (the paper's Lemma 2, section 5.2).

At every settling step under the learned energy we compare
    g~ : the update direction the operator actually computed (gradient of the learned total energy),
    g  : the gradient of the analytic consistency energy at the same state, same state space,
both with pinned coordinates zeroed, and report
    delta_raw = |g~ - g| / |g|,     delta_cal = |alpha g~ - g| / |g|,     cosine(g~, g),
where alpha > 0 is one least-squares scale per critic (learned energies have an arbitrary scale).

Lemma 2 says: if |e| <= delta |g| with delta < 1 and eta < 2 (1 - delta) / (L (1 + delta)^2), the
step s - eta (g + e) decreases the analytic energy. Here the applied step is
s - lr c g~ = s - (lr c / alpha) (alpha g~), so the lemma's eta is lr c / alpha (c: the clip factor),
its g + e is alpha g~, and L is estimated locally by Hessian-vector power iteration.
"""
from __future__ import annotations

import numpy as np
import torch

from settling.energies.analytic import energy_and_grad


def relative_error(g_learned: torch.Tensor, g: torch.Tensor, alpha: float = 1.0) -> torch.Tensor:
    """(B,) |alpha g~ - g| / |g| (inf where |g| = 0)."""
    return torch.linalg.vector_norm(alpha * g_learned - g, dim=-1) / torch.linalg.vector_norm(g, dim=-1)


def cosine(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    return (a * b).sum(-1) / (torch.linalg.vector_norm(a, dim=-1) * torch.linalg.vector_norm(b, dim=-1)).clamp_min(1e-300)


def fit_scale(g_learned: torch.Tensor, g: torch.Tensor) -> float:
    """alpha = argmin_a sum |a g~ - g|^2 = <g~, g> / |g~|^2 over all rows (may be <= 0: reported)."""
    return float((g_learned * g).sum() / g_learned.pow(2).sum().clamp_min(1e-300))


def local_lipschitz(energy, state: torch.Tensor, context, *, iters: int = 20, free: torch.Tensor | None = None,
                    seed: int = 0) -> torch.Tensor:
    """(B,) largest |eigenvalue| of the analytic energy's Hessian at each state, by power iteration
    on Hessian-vector products (autograd double backward), restricted to the ``free`` coordinates."""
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


class AlignmentRecorder:
    """A ``settle`` step hook that records, per step and sample, what the lemma check needs."""

    def __init__(self, analytic_energy, constraint, free: torch.Tensor, lr: float, *, lipschitz_iters: int = 20):
        self.analytic, self.constraint, self.free, self.lr = analytic_energy, constraint, free, lr
        self.iters = lipschitz_iters
        self.rows = {k: [] for k in ("g_learned", "g", "applied_scale", "E_analytic", "E_constraint", "L")}

    def __call__(self, k, s, g_learned, applied, context):
        e_a, g = energy_and_grad(self.analytic, s, context)
        g = g * self.free
        self.rows["g_learned"].append(g_learned.detach())
        self.rows["g"].append(g)
        # The clip factor c: applied = c g~ (c = 1 when unclipped).
        gn = torch.linalg.vector_norm(g_learned, dim=1)
        self.rows["applied_scale"].append(torch.linalg.vector_norm(applied, dim=1) / gn.clamp_min(1e-300))
        self.rows["E_analytic"].append(e_a)
        self.rows["E_constraint"].append(self.constraint(s, context).detach())
        self.rows["L"].append(local_lipschitz(self.analytic, s, context, iters=self.iters, free=self.free, seed=k))

    def finish(self, final_state, context) -> dict:
        """Stack to (K, B, ...) and add the analytic energy after the last step."""
        out = {k: torch.stack(v) for k, v in self.rows.items()}
        e_final = self.analytic(final_state, context).detach()
        out["E_analytic_next"] = torch.cat((out["E_analytic"][1:], e_final[None]))
        out["lr"] = self.lr
        return out


def _quantiles(x: torch.Tensor) -> dict:
    x = x[torch.isfinite(x)].double().cpu().numpy()
    if x.size == 0:
        return {"median": None, "p10": None, "p90": None, "n": 0}
    return {"median": float(np.median(x)), "p10": float(np.percentile(x, 10)), "p90": float(np.percentile(x, 90)),
            "n": int(x.size)}


def alignment_report(rec: dict, *, tol: float = 1e-6, alpha: float | None = None) -> dict:
    """Every statistic of the issue, over all steps and over steps where the constraint is active."""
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
    L = rec["L"].flatten()
    bound = 2 * (1 - d_cal) / (L * (1 + d_cal) ** 2)
    held = keep & (d_cal < 1) & (eta_applied < bound)
    decreased = rec["E_analytic_next"].flatten() < rec["E_analytic"].flatten()

    def block(mask):
        m = mask & keep
        return {
            "n_states": int(mask.sum()),
            "excluded_fraction": float(1 - m.sum() / mask.sum()) if mask.any() else None,
            "delta_raw": _quantiles(d_raw[m]), "delta_cal": _quantiles(d_cal[m]), "cosine": _quantiles(cos[m]),
            "frac_delta_cal_lt_1": float((d_cal[m] < 1).double().mean()) if m.any() else None,
            "L_local": _quantiles(L[m]), "lemma_step_bound": _quantiles(bound[m & (d_cal < 1)]),
            "applied_step": _quantiles(eta_applied[m]),
            "lemma": {
                "conditions_held": int((held & mask).sum()),
                "descent_when_held": float(decreased[held & mask].double().mean()) if (held & mask).any() else None,
                "conditions_failed": int((m & ~held).sum()),
                "descent_when_failed": float(decreased[m & ~held].double().mean()) if (m & ~held).any() else None,
                # delta_cal < 1 alone, whatever the step size: is the step-size condition the binding one?
                "delta_cal_lt_1": int((m & (d_cal < 1)).sum()),
                "descent_when_delta_cal_lt_1": float(decreased[m & (d_cal < 1)].double().mean())
                if (m & (d_cal < 1)).any() else None,
            },
        }

    return {"alpha": alpha, "tol": tol, "lr": lr, "all_steps": block(torch.ones_like(keep)),
            "constraint_active": block(active), "constraint_inactive": block(~active)}

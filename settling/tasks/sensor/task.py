"""Illustration III of the paper: conflicting-evidence sensor fusion, made quantitative.

Two sensors report z1 and z2 of a d-dimensional quantity, each with isotropic Gaussian noise of
std sigma. The consistency energy is the negative log of the equal evidence mixture,

    E(s) = -log( 1/2 exp(-|s - z1|^2 / 2 sigma^2) + 1/2 exp(-|s - z2|^2 / 2 sigma^2) )
           + lam * |s - (z1 + z2) / 2|^2                            (optional anchor to the mean)

(the Gaussian normalising constant is dropped; the anchor is the operator's ``lam_anchor`` term, anchored
to the proposal). Mean aggregation answers m = (z1 + z2) / 2, and Settling starts there.

The closed-form facts the experiment is checked against, with Delta = |z1 - z2|, delta = Delta / 2 sigma,
kappa = 1 + 2 lam sigma^2 and x the offset from m along (z2 - z1):

- stationarity: kappa x = (Delta / 2) tanh(x Delta / 2 sigma^2);  E(m) = Delta^2 / 8 sigma^2;
- the curvature at m along (z2 - z1) is (kappa - delta^2) / sigma^2, so m is the stable consensus
  for Delta < Delta_c = 2 sigma sqrt(kappa) and a local maximum along that axis above it
  (for lam = 0: the mixture is bimodal exactly when Delta > 2 sigma);
- a supercritical pitchfork: just above Delta_c, |x| = sqrt(3 sigma kappa^(-3/2) (Delta - Delta_c)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch
from scipy.optimize import brentq

from settling.context import BatchedContext
from settling.energies.base import Energy
from settling.errors import require
from settling.states import Euclidean
from settling.tasks.base import Task


@dataclass(frozen=True)
class SensorContext(BatchedContext):
    """A batch of two-sensor readings. ``anchor`` is the centre of the optional anchor term."""

    z1: torch.Tensor                       # (B, D) reading of sensor 1
    z2: torch.Tensor                       # (B, D) reading of sensor 2
    sigma: torch.Tensor                    # (B,)   noise std of both sensors
    seeds: torch.Tensor                    # (B,)   int64: names the tie-break stream of each context
    anchor: Optional[torch.Tensor] = None  # (B, D)

    def mean(self) -> torch.Tensor:
        """(B, D) the mean aggregate (z1 + z2) / 2."""
        return 0.5 * (self.z1 + self.z2)

    def separation(self) -> torch.Tensor:
        """(B,) |z1 - z2|."""
        return torch.linalg.vector_norm(self.z2 - self.z1, dim=1)


def sensor_contexts(separations, sigma: float, *, dim: int = 1, centre: float = 0.0, seed: int = 0,
                    dtype=torch.float64, device=None) -> SensorContext:
    """One context per separation: z1,2 = centre -/+ (separation / 2) u, with u a unit direction.

    ``u`` is the first axis for ``dim == 1`` and a direction drawn once from default_rng(seed) otherwise,
    so the bifurcation does not sit on a coordinate axis. Context b gets seed ``seed + b``.
    """
    sep = np.asarray(separations, dtype=np.float64)                           # (B,)
    if dim == 1:
        u = np.ones(1)
    else:
        u = np.random.default_rng(seed).normal(size=dim)
        u /= np.linalg.norm(u)
    m = np.full(dim, float(centre))
    z1 = m[None] - 0.5 * sep[:, None] * u[None]                               # (B, D)
    z2 = m[None] + 0.5 * sep[:, None] * u[None]
    as_t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)  # noqa: E731
    return SensorContext(as_t(z1), as_t(z2), as_t(np.full(len(sep), float(sigma))),
                         torch.arange(seed, seed + len(sep), dtype=torch.int64, device=device))


class EvidenceMixtureEnergy(Energy):
    """-log(1/2 N(s; z1, sigma^2 I) + 1/2 N(s; z2, sigma^2 I)), without the normalising constant."""

    def forward(self, state, context):
        # Written with differentiable ops only, so that autograd through ``forward`` is a real check.
        var = context.sigma.pow(2)[:, None]                                   # (B, 1)
        a = torch.stack(((state - context.z1).pow(2).sum(1), (state - context.z2).pow(2).sum(1)), 1)
        return -torch.logsumexp(-0.5 * a / var, dim=1) + math.log(2.0)        # (B,)

    def energy_and_grad(self, state, context):
        var = context.sigma.pow(2)[:, None]                                   # (B, 1)
        d1, d2 = state - context.z1, state - context.z2                       # (B, D)
        logits = -0.5 * torch.stack((d1.pow(2).sum(1), d2.pow(2).sum(1)), 1) / var   # (B, 2)
        e = -torch.logsumexp(logits, dim=1) + math.log(2.0)                   # (B,)
        w = torch.softmax(logits, dim=1)                                      # (B, 2) responsibilities
        return e, (w[:, :1] * d1 + w[:, 1:] * d2) / var                       # (B, D)


class MeanReading(torch.nn.Module):
    """The mean aggregate (z1 + z2) / 2: the squared-loss answer, and Settling's proposal."""

    def forward(self, context) -> torch.Tensor:
        return context.mean()


@dataclass
class SensorConfig:
    """Two sensors with isotropic Gaussian noise of std ``sigma`` on a ``dim``-dimensional quantity."""

    _target_: str = "settling.tasks.sensor.task.SensorTask"   # the task's class
    sigma: float = 1.0               # sensor noise std
    dim: int = 1                     # dimension of the fused state
    centre: float = 0.0              # every coordinate of the mean (z1 + z2) / 2
    seed: int = 0                    # context b of a sweep has seed seed + b (its tie-break stream); dim > 1: the axis

    def __post_init__(self):
        require(self.sigma > 0, "sigma", "> 0", self.sigma)
        require(self.dim >= 1, "dim", ">= 1", self.dim)


class SensorTask(Task):
    """Conflicting-evidence sensor fusion: contexts are separations Delta, the state is the fused reading."""

    name = "sensor"
    Config = SensorConfig

    def __init__(self, cfg: SensorConfig = None, *, dtype=torch.float64, device="cpu", progress: bool = True):
        self.cfg = SensorConfig() if cfg is None else cfg
        self.space = Euclidean(self.cfg.dim)
        self.dtype, self.device = dtype, device

    def contexts(self, separations) -> "SensorContext":
        c = self.cfg
        return sensor_contexts(separations, c.sigma, dim=c.dim, centre=c.centre, seed=c.seed, dtype=self.dtype,
                               device=self.device)

    def analytic_energy(self):
        return EvidenceMixtureEnergy()

    def mean_proposal(self):
        return MeanReading()

    def score(self, output, contexts) -> dict:
        """|s* - mean|, its signed offset toward z2, and the evidence energy at the mean and at s*."""
        state, mean = output.paths, contexts.mean()
        energy = self.analytic_energy()
        return {"valid": ~output.diverged, "diverged": output.diverged,
                "amplitude": torch.linalg.vector_norm(state - mean, dim=1),
                "signed_offset": ((state - mean) * branch_axis(contexts)).sum(1),
                "energy_mean": energy(mean, contexts)}

    def summarise(self, per_context: dict, contexts) -> dict:
        return {"n": len(contexts), "diverged": int(per_context["diverged"].sum())}


def branch_axis(ctx) -> torch.Tensor:
    """(B, D) unit vector from z1 to z2 (the first axis where they coincide)."""
    d = ctx.z2 - ctx.z1
    n = torch.linalg.vector_norm(d, dim=1, keepdim=True)
    first = torch.zeros_like(d)
    first[:, 0] = 1.0
    return torch.where(n > 0, d / n.clamp_min(1e-300), first)


# --- closed forms and the independent numerical reference ----------------------------------------

def critical_separation(sigma: float, lam_anchor: float = 0.0) -> float:
    """Delta_c = 2 sigma sqrt(1 + 2 lam sigma^2): where the mean loses stability."""
    return 2.0 * sigma * math.sqrt(1.0 + 2.0 * lam_anchor * sigma ** 2)


def branch_prefactor(sigma: float, lam_anchor: float = 0.0) -> float:
    """C in |x| ~ C sqrt(Delta - Delta_c) just above Delta_c: sqrt(3 sigma kappa^(-3/2))."""
    kappa = 1.0 + 2.0 * lam_anchor * sigma ** 2
    return math.sqrt(3.0 * sigma * kappa ** -1.5)


def mean_energy(separation, sigma: float):
    """E at the mean, Delta^2 / 8 sigma^2 (both components are equally far away)."""
    return np.asarray(separation, dtype=np.float64) ** 2 / (8.0 * sigma ** 2)


def branch_amplitude(separation: float, sigma: float, lam_anchor: float = 0.0) -> float:
    """|x| of the stable off-mean branch, by brentq on kappa x - (Delta/2) tanh(x Delta / 2 sigma^2);
    0 at or below Delta_c, where the mean is the only stationary point."""
    kappa = 1.0 + 2.0 * lam_anchor * sigma ** 2
    half = 0.5 * float(separation)
    if float(separation) <= critical_separation(sigma, lam_anchor):
        return 0.0
    f = lambda x: kappa * x - half * math.tanh(x * separation / (2.0 * sigma ** 2))  # noqa: E731
    # f < 0 just right of 0 (slope kappa - delta^2 < 0) and f(half / kappa) = half (1 - tanh) > 0.
    lo = 1e-9 * half / kappa
    if f(lo) >= 0.0:            # within rounding of Delta_c: the root is indistinguishable from 0
        return 0.0
    return brentq(f, lo, half / kappa, xtol=1e-14, rtol=1e-14, maxiter=500)

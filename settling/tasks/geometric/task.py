"""The paper's geometric task for the harness: ``GeometricTask`` and its config.

Contexts, the state space (start and goal pinned), the validity rule and metrics
(``settling.tasks.geometric.core``), the analytic energy (the obstacle barrier, its weights in the
task's config), the analytic proposal (the conditional mean), and the training data of
``settling.tasks.geometric.data`` for the learned models.
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch

from settling.energies.analytic import ObstacleBarrier, Smoothness
from settling.energies.base import EnergySum
from settling.errors import require
from settling.logs import get_logger
from settling.states import STATE_KINDS, make_state_space
from settling.tasks.base import Task
from settling.tasks.geometric import plots_learned
from settling.tasks.geometric.core import (
    ENERGY_RADIUS,
    N_WAYPOINTS,
    ConditionalMean,
    GeometricContext,
    is_valid,
    make_contexts,
    path_metrics,
    summarize,
)
from settling.tasks.geometric.data import DataConfig, critic_pairs, demonstrations
from settling.tasks.paths import GOAL, START

log = get_logger(__name__)

# The ranges the paper's operator was run in here; a value outside is legal, and warned about once.
VALIDATED = {"lr": (1e-4, 0.05), "sigma": (0.0, 0.5), "steps": (0, 5000), "clip": (0.1, 10.0)}
_warned: set = set()


@dataclass
class GeometricConfig:
    """The paper's task: its state space, its analytic energy's weights, and its learned models' data."""

    _target_: str = "settling.tasks.geometric.task.GeometricTask"   # the task's class
    state: str = "spline"          # 'spline' (the 7 released control-point heights) or 'waypoints' (40 x 2)
    lam_obs: float = 80.0          # weight of the obstacle barrier (radius 0.30)
    lam_smooth: float = 0.0        # weight of the smoothness term in the constraint energy (0: none)
    data: DataConfig = field(default_factory=DataConfig)    # the learned models' training data

    def __post_init__(self):
        require(self.state in STATE_KINDS, "state", f"one of {STATE_KINDS}", self.state)
        for key in ("lam_obs", "lam_smooth"):
            require(math.isfinite(getattr(self, key)) and getattr(self, key) >= 0, key, "finite and >= 0",
                    getattr(self, key))


class GeometricTask(Task):
    """The paper's A-to-B task around two obstacles."""

    name = "geometric"
    Config = GeometricConfig

    def __init__(self, cfg: GeometricConfig = None, *, dtype=torch.float64, device="cpu", progress: bool = True):
        self.cfg = cfg = GeometricConfig() if cfg is None else cfg
        self.space = make_state_space(cfg.state, N_WAYPOINTS, start=START, goal=GOAL).to(dtype=dtype, device=device)
        self.dtype, self.device = dtype, device

    def contexts(self, seeds, jitter: float = 0.08) -> GeometricContext:
        return make_contexts(seeds, jitter, dtype=self.dtype, device=self.device)

    def score(self, output, contexts) -> dict:
        per = path_metrics(output.paths, contexts, output.diverged)
        per["valid"] = per["success"]
        return per

    def summarise(self, per_context: dict, contexts) -> dict:
        return summarize(per_context, contexts.seeds)

    def analytic_energy(self):
        """E_constraint: the obstacle barrier (plus smoothness if weighted)."""
        terms = [ObstacleBarrier(self.space, self.cfg.lam_obs, radius=ENERGY_RADIUS)]
        if self.cfg.lam_smooth > 0:
            terms.append(Smoothness(self.space, self.cfg.lam_smooth))
        return EnergySum(terms)

    def mean_proposal(self):
        return ConditionalMean(self.space)

    def check_operator(self, op, key: str = "operator") -> None:
        """Warn once per value outside the ranges the paper's operator was run in here."""
        for name, (lo, hi) in VALIDATED.items():
            v = getattr(op, name)
            if v is not None and not lo <= v <= hi and (key, name, v) not in _warned:
                _warned.add((key, name, v))
                log.warning("%s.%s=%g is outside what this operator was validated for [%g, %g]; expect instability",
                            key, name, v, lo, hi)

    # --- learning ---------------------------------------------------------------------------------
    def model_kwargs(self) -> dict:
        return {"space": self.space.spec(), "features": {"dim": 2}}

    def training_data(self, kind: str):
        if kind == "demonstrations":
            return demonstrations(self.cfg.data, self.space)
        if kind == "critic_pairs":
            return critic_pairs(self.cfg.data, self.space)
        return super().training_data(kind)

    def mined_bad(self, states, contexts):
        return ~is_valid(self.space.decode(states), contexts)

    def record(self, kind: str) -> dict:
        cfg = asdict(self.cfg)
        cfg["data"] = {k: v for k, v in cfg["data"].items() if k != "cache_dir"}
        return cfg

    def training_figures(self, model) -> dict:
        return plots_learned.training_figures(self, model)

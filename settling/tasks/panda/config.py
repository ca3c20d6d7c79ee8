"""The Panda task's config (``task.PandaTask``): the problems, the state, the judge, the analytic energy, the
sphere model's verdict, and the data of the learned models."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional

from settling.errors import require
from settling.tasks.panda.planner import PlannerConfig


@dataclass
class DataConfig:
    """The training problems and their demonstrations."""

    seed: int = 0                    # the training stream (perturbations, the planner's seeds, the held-out split)
    variants: int = 10               # perturbed copies of each training original (goal re-solved by IK), beside it
    repeats: int = 2                 # plans per training problem (original and copies)
    shift: float = 0.02              # the scene's shift in x and y (m, std)
    yaw: float = 0.05                # the scene's turn about the base's z axis (rad, std)
    jitter: float = 0.01             # each object's own shift (m, std)
    max_goal_depth: float = 0.02     # a copy's goal may touch an object by at most this (m)
    heldout: float = 0.4             # share of the training originals held out with their copies (0.4: 140 of 350)
    chunk: int = 16                  # originals per cached chunk of the build (a killed build resumes; no data changes)
    planner: PlannerConfig = field(default_factory=PlannerConfig)

    def __post_init__(self):
        require(self.seed >= 0, "seed", ">= 0", self.seed)
        require(self.variants >= 0, "variants", ">= 0", self.variants)
        require(self.repeats >= 1, "repeats", ">= 1", self.repeats)
        for key in ("shift", "yaw", "jitter", "max_goal_depth"):
            require(getattr(self, key) >= 0, key, ">= 0", getattr(self, key))
        require(0 < self.heldout < 1, "heldout", "in (0, 1)", self.heldout)
        require(self.chunk >= 1, "chunk", ">= 1", self.chunk)


@dataclass
class EnergyConfig:
    """The analytic energy's weights (``energy.PathEnergy``)."""

    margin: float = 0.05             # sphere clearance below which the collision hinge acts (m)
    collision: float = 1000.0        # weight of the squared collision hinges
    smooth: float = 1.0              # weight of the smoothness term (W - 1) sum |q_{w+1} - q_w|^2
    limits: float = 1000.0           # weight of the squared joint-limit excesses
    substeps: int = 4                # configurations per segment the collision term reads (1: the waypoints alone)
    ends: int = 16                   # configurations in the first and last segment (0: substeps, as the others)
    goal_allowance: bool = True      # cap each pair's margin at the goal's own clearance of it (the judge's goal rule)
    spacing: float = 0.0             # in [0, 1): the smoothness term's time grid, even (0) to the ends' cosine grid

    def __post_init__(self):
        for key in ("margin", "collision", "smooth", "limits"):
            require(getattr(self, key) >= 0, key, ">= 0", getattr(self, key))
        require(self.substeps >= 1, "substeps", ">= 1", self.substeps)
        require(self.ends >= 0, "ends", ">= 0 (0: substeps)", self.ends)
        require(0 <= self.spacing < 1, "spacing", "in [0, 1) (0: the even time grid)", self.spacing)


@dataclass
class VerdictConfig:
    """The sphere model's verdict (``energy.SphereVerdict``), by which the multi-start rows pick a start."""

    clearance: float = 0.0           # a start is called free where every sphere is this clear of every primitive (m)
    substeps: int = 0                # configurations per segment it reads (0: the energy's substeps and ends)

    def __post_init__(self):
        require(self.clearance >= 0, "clearance", ">= 0", self.clearance)
        require(self.substeps >= 0, "substeps", ">= 0 (0: the energy's)", self.substeps)


@dataclass
class PairsConfig:
    """The critic's pairs: each training problem's demonstrations are the positives; the negatives are the
    straight line and the demonstrations bent by smooth noise (sines of 1..3 half-periods along the path, each
    joint's amplitude N(0, sigma)), one per sigma, ``per_sigma`` times. Near misses: the demonstration bent as
    little as ``near_sigmas``, ``near_per_sigma`` times each, and judged: a bend the judge passes is one more
    positive, one it rejects one more negative (a slot left empty takes the demonstration, or a bent negative),
    so that a valid and an invalid path differ by as little as a contact, and only the obstacle term can tell
    them apart."""

    sigmas: list = field(default_factory=lambda: [0.15, 0.4])   # rad
    per_sigma: int = 2               # bent negatives per sigma and demonstration
    near_sigmas: list = field(default_factory=list)   # near misses: small bends the judge labels (rad; []: none)
    near_per_sigma: int = 2          # near-miss bends per near sigma and demonstration

    def __post_init__(self):
        require(len(self.sigmas) >= 1 and all(s > 0 for s in self.sigmas), "sigmas", "a non-empty list of values > 0",
                list(self.sigmas))
        require(all(s > 0 for s in self.near_sigmas), "near_sigmas", "a list of values > 0", list(self.near_sigmas))
        for key in ("per_sigma", "near_per_sigma"):
            require(getattr(self, key) >= 1, key, ">= 1", getattr(self, key))


@dataclass
class PandaConfig:
    """The problems, the state, the judge, the analytic energy, and the data of the learned models."""

    _target_: str = "settling.tasks.panda.task.PandaTask"   # the task's class
    cache_dir: str = "data/cache"    # where the problems and the training set are cached (<cache_dir>/panda)
    waypoints: int = 16              # W, the start and the goal included
    test_per_family: int = 50        # test problems per family (the rest are training problems)
    split_seed: int = 0              # the permutation that picks them
    test_limit: Optional[int] = None  # evaluate only the first n test problems of each family (null: all)
    train_limit: Optional[int] = None  # train on only the first n training problems of each family (null: all)
    resolution: float = 0.02         # the judge's largest joint step between checked configurations (rad)
    goal_slack: float = 0.001        # how much deeper than at the goal a goal contact may be on the last segment (m)
    self_collision: bool = True      # the judge checks the arm against itself (the pairs MoveIt's SRDF checks)
    goal_rule: str = "last_segment"  # the goal's own contacts: hand and fingers, last segment ('path': any link, anywhere)
    energy: EnergyConfig = field(default_factory=EnergyConfig)
    verdict: VerdictConfig = field(default_factory=VerdictConfig)
    data: DataConfig = field(default_factory=DataConfig)
    pairs: PairsConfig = field(default_factory=PairsConfig)

    def __post_init__(self):
        require(self.waypoints >= 3, "waypoints", ">= 3", self.waypoints)
        require(0 < self.test_per_family < 100, "test_per_family", "in 1..99", self.test_per_family)
        for key in ("test_limit", "train_limit"):
            require(getattr(self, key) is None or getattr(self, key) >= 1, key, "null or >= 1", getattr(self, key))
        require(self.resolution > 0, "resolution", "> 0", self.resolution)
        require(self.goal_slack >= 0, "goal_slack", ">= 0", self.goal_slack)
        require(self.goal_rule in ("last_segment", "path"), "goal_rule", "'last_segment' or 'path'", self.goal_rule)
        require(self.verdict.clearance <= self.energy.margin, "verdict.clearance",
                f"<= energy.margin = {self.energy.margin} (the pairs the energy reads)", self.verdict.clearance)

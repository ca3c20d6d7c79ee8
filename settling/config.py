"""Typed schemas for the Hydra configs, so that a typo is an error and not a silent default.

``register_configs()`` stores ``EvalSchema`` as ``eval_schema``; ``configs/eval.yaml`` lists it
first in its defaults, so every key of every experiment file is checked against it.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Dict, List, Optional

from hydra.core.config_store import ConfigStore

from settling.data import DataConfig
from settling.learning.loop import TrainerConfig
from settling.learning.losses import CriticLossConfig
from settling.methods.settling import OperatorConfig
from settling.tasks.slalom import PlannerConfig, SlalomTaskConfig

# The repository's configs/ (the package is installed editable from the repository).
CONFIG_DIR = str(Path(__file__).resolve().parents[1] / "configs")


@dataclass
class ContextsConfig:
    first_seed: int = 0      # context seed i means numpy.random.default_rng(i)
    n: int = 100
    jitter: float = 0.08


@dataclass
class SweepConfig:
    enabled: bool = True
    jitters: List[float] = field(default_factory=lambda: [0.0, 0.04, 0.08, 0.12, 0.16, 0.20])
    sigmas: List[float] = field(default_factory=lambda: [0.05, 0.10, 0.20, 0.30, 0.40, 0.50])
    jitter_sigma: float = 0.30   # sigma held fixed during the jitter sweep
    sigma_jitter: float = 0.08   # jitter held fixed during the sigma sweep


@dataclass
class FiguresConfig:
    enabled: bool = True
    formats: List[str] = field(default_factory=lambda: ["png", "pdf"])
    animation: bool = True
    # Dynamics snapshots and animation (docs/protocol.md, "The released figures").
    dynamics_lr: float = 0.006
    dynamics_sigma: float = 0.025
    dynamics_seed: int = 42
    dynamics_steps: int = 120
    snapshots: List[int] = field(default_factory=lambda: [0, 10, 30, 60, 120])
    # Ambiguity sweep.
    ambiguity_n: int = 30
    ambiguity_max: float = 0.5
    ambiguity_steps: int = 100
    ambiguity_seed: int = 17
    commitment_seeds: int = 100
    commit_threshold: float = 0.15


@dataclass
class BenchConfig:
    batch_sizes: List[int] = field(default_factory=lambda: [100, 1000, 10000])
    steps: int = 120
    repeats: int = 3             # timed passes per point after one warm-up: best and median
    loop_contexts: int = 10      # contexts per point the Python-loop reference runs, extrapolated to contexts.n


@dataclass
class SensorConfig:
    """Illustration III (experiment=sensor_fusion): two sensors at separation Delta, noise sigma."""

    sigma: float = 1.0               # sensor noise std
    dim: int = 1                     # dimension of the fused state
    centre: float = 0.0              # every coordinate of the mean (z1 + z2) / 2
    separation_max: float = 4.0      # sweep Delta over linspace(0, separation_max, separation_n)
    separation_n: int = 161
    lam_anchor: float = 0.0          # weight of |s - mean|^2; 0 keeps the closed form Delta_c = 2 sigma
    steps: int = 3000
    lr: float = 1.0                  # stable for lr < 2 sigma^2 / (1 + 2 lam_anchor sigma^2)
    tie_break: float = 1e-3          # std of the one-time tie-break; context b uses default_rng(seed + b)
    seed: int = 0
    tol: float = 1e-8                # converged: final gradient norm below tol
    amplitude_threshold: float = 1e-2  # |s* - mean| above this counts as a selected branch
    refine_n: int = 41               # the onset fit sweep: linspace(lo, lo + refine_span sigma) above the zoomed bracket
    refine_span: float = 0.02        # in units of sigma; the onset is fitted only this close to Delta_c
    refine_steps: int = 20000        # descent slows critically near Delta_c (rate ~ lr |Delta - Delta_c|)
    figure_separation: float = 3.0   # the separation of the energy-field and trajectory panels
    figure_steps: int = 60


@dataclass
class SemanticConfig:
    """Illustration II (experiment=semantic): (a) the paper's panels, (b) the embedding measurement."""

    temperature: float = 0.05        # T in the calibrated state softmax(similarity / T)
    alpha: float = 3.0               # commitment strength of stage 2 (K = 2 equal scores: alpha_c = 1)
    lr: float = 1.5                  # logit descent is slow for tiny weights (rate ~ lr p_k); lr < 2 is stable
    stage1_steps: int = 800
    stage2_steps: int = 800
    tie_break: float = 1e-2          # std of the one-time tie-break on the stage-2 logits
    seed: int = 0
    tol: float = 1e-3
    commit_threshold: float = 0.9    # committed: largest weight above this
    # (a) illustrations
    lambda_c: float = 0.72           # the paper's illustrative transition point
    m0: float = 0.2
    beta: float = 1.0
    lambda_n: int = 51
    alphas: List[float] = field(default_factory=lambda: [0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 5.0])
    synthetic_n: int = 400           # instances of the synthetic risk-commitment population
    # (b) measured with all-MiniLM-L6-v2 (the optional extra [semantic])
    embedding: str = "auto"          # 'auto': run (b) when the extra is installed; 'required'; 'off'
    data: str = "data/semantic/items.json"   # relative paths are read from the repository root
    max_items: Optional[int] = None  # the first max_items items (None: all)
    ambiguity_n: int = 41            # lambda grid linspace(0, 1, ambiguity_n)
    bootstrap: int = 2000
    bootstrap_seed: int = 0


@dataclass
class LearnedConfig:
    heldout_first_seed: int = 1000     # held-out evaluation contexts (never used in training)
    heldout_n: int = 100
    heldout_jitter: float = 0.20
    alignment_tol: float = 1e-6        # states with |g| <= tol are excluded from delta statistics
    lipschitz_iters: int = 20
    sweep: bool = True
    samplers: Dict[str, Any] = field(default_factory=dict)   # method specs run when their models' checkpoints are given


@dataclass
class SlalomModel:
    """A learned slalom model: ``type`` says what it is (mse, mdn, ddpm, ibc, critic,
    comp_critic), ``encoder`` how it reads the obstacles ('flat': the padded 4 x K vector, 'set': a
    set encoder over the obstacles, for any K). The rest is its size and its training."""

    type: str = "mse"
    encoder: str = "flat"
    encoder_width: int = 64
    steps: int = 5000
    batch_size: int = 256
    lr: float = 1e-3
    hidden: int = 128
    depth: int = 3


@dataclass
class SlalomCritic(SlalomModel):
    type: str = "critic"
    steps: int = 15000
    hidden: int = 256
    margin: float = 1.0
    energy_reg: float = 0.01
    grad_reg: float = 0.1
    positive_margin: float = 0.02          # positives clear every obstacle by clearance + this
    positive_length_ratio: float = 1.05    # demonstrations longer than this x the shortest are negatives
    quality_gap: float = 0.05              # an inflated demonstration this much longer is a negative
    inflate: List[float] = field(default_factory=lambda: [1.2, 2.0])
    pos_noise: float = 0.005
    noise_scales: List[float] = field(default_factory=lambda: [0.03, 0.1, 0.2])
    candidates_per_context: int = 48
    positives_per_context: int = 8
    negatives_per_context: int = 16
    hard_negatives: bool = True            # mine negatives by settling with mining_method on the current critic
    mining_method: str = "settle_mse_critic"
    hard_every: int = 500
    hard_contexts: int = 2048
    hard_fraction: float = 0.5             # share of each batch's negatives from the mined pool, once it exists
    # 'quality': negatives are invalid states AND valid but longer ones (longer-class, inflated, mined-long
    # demonstrations), positives only short-class demonstrations (a path-quality term the paper's loss lacks);
    # 'invalid_only': the paper's s- not in V(c): negatives fail the validity rule (also when mined), and every
    # valid demonstration of any class may be a positive (positive_margin still applies).
    negatives: str = "quality"
    # comp_critic only: the obstacle potential's window and scale, the largest radius it reads, and the
    # path-quality MLP's width.
    reach: float = 0.1
    scale: float = 0.05
    max_radius: float = 0.15
    quality_hidden: int = 32


@dataclass
class SlalomMDN(SlalomModel):
    type: str = "mdn"
    steps: int = 8000
    components: int = 8
    sigma_min: float = 0.01            # floor on every component std (standardised units)


@dataclass
class SlalomDDPM(SlalomModel):
    type: str = "ddpm"
    steps: int = 15000
    hidden: int = 256
    diffusion_steps: int = 200         # sampled at fewer by respacing (the method's steps)


@dataclass
class SlalomIBC(SlalomModel):
    type: str = "ibc"
    steps: int = 2000                  # each step also runs Langevin on the negatives: ~0.1 s a step here
    batch_size: int = 128
    negatives: int = 32                # per positive: uniform in the training box ...
    langevin_fraction: float = 0.5     # ... this share refined by Langevin on the current energy
    langevin_steps: int = 3
    langevin_step_size: float = 0.01
    langevin_noise: float = 0.1
    near_fraction: float = 0.25        # ... and this share the positive + N(0, near_sigma^2) (standardised)
    near_sigma: float = 0.1


def _set(cls, **kw):
    return field(default_factory=lambda: cls(encoder="set", **kw))


def _comp_critic() -> SlalomCritic:
    return SlalomCritic(type="comp_critic", hidden=32, depth=2, steps=4000, batch_size=128, grad_reg=0.0,
                        energy_reg=0.01, mining_method="settle_mdn_set_comp_x4", hard_every=1000, hard_contexts=256)


@dataclass
class SlalomModels:
    """Every learned model a method may name. The flat ones read K <= max(train_ks) only."""

    mse: SlalomModel = field(default_factory=SlalomModel)
    critic: SlalomCritic = field(default_factory=SlalomCritic)
    mdn: SlalomMDN = field(default_factory=SlalomMDN)
    ddpm: SlalomDDPM = field(default_factory=SlalomDDPM)
    ibc: SlalomIBC = field(default_factory=SlalomIBC)
    mse_set: SlalomModel = _set(SlalomModel)
    mdn_set: SlalomMDN = _set(SlalomMDN)
    ddpm_set: SlalomDDPM = _set(SlalomDDPM)
    ibc_set: SlalomIBC = _set(SlalomIBC)
    comp_critic: SlalomCritic = field(default_factory=_comp_critic)


@dataclass
class SlalomPareto:
    """The compute sweep at K = sensitivity_k (the Pareto plot)."""

    ddpm_steps: List[int] = field(default_factory=lambda: [10, 25, 50, 100, 200])   # DDPM denoising steps
    starts: List[int] = field(default_factory=lambda: [1, 2, 4, 8])                  # multi-start and best-of-N
    settle_fractions: List[float] = field(default_factory=lambda: [0.125, 0.25, 0.5, 1.0])   # x operator.steps
    # (starts, steps) of multi-start Settling at small budgets, to compare at <= 1/5 of DDPM's evaluations
    small: List[List[int]] = field(default_factory=lambda: [[1, 4], [1, 8], [2, 4]])


@dataclass
class SlalomConfig:
    task: SlalomTaskConfig = field(default_factory=SlalomTaskConfig)
    planner: PlannerConfig = field(default_factory=PlannerConfig)
    train_ks: List[int] = field(default_factory=lambda: [2, 3, 4, 5, 6])   # the K's models are trained on
    ks: List[int] = field(default_factory=lambda: [2, 3, 4, 5, 6, 8, 10])  # the K's methods are evaluated on
    reference_classes: int = 64        # classes the planner settles per evaluation context (the shortest reference)
    eval_first_seed: int = 0
    eval_seed_stride: int = 100000     # K = k uses seeds eval_first_seed + k * stride + (0 .. eval_n - 1)
    eval_n: int = 500
    eval_n_crowded: Optional[int] = 300   # contexts per K for K >= task.crowded_from (None: eval_n)
    train_seed: int = 0
    train_contexts: int = 3000
    heldout_contexts: int = 200
    cache_dir: str = "data/cache"
    models_dir: Optional[str] = None   # reuse checkpoints trained there under the same config (None: <run>/models)
    train_workers: int = 2             # models without a critic's dependencies train in this many processes at once
    progress: bool = True
    train_tensorboard: bool = True     # TensorBoard curves of every model's training, in <models_dir>/<model>/tb
    models: SlalomModels = field(default_factory=SlalomModels)     # what each learned model is and how it trains
    methods: Dict[str, Any] = field(default_factory=dict)           # method specs (configs/method/*.yaml)
    # Every learned model here reads the obstacles through the same set encoder (a fair comparison, and
    # defined for any K): the baselines, then Settling on the compositional critic (single start, the
    # paper's form, and multi-start), then the same starts on the analytic energy (the ceiling).
    # experiment=slalom_full adds the flat-MLP versions of the baselines and of Settling.
    run: List[str] = field(default_factory=lambda: [
        "mse_set", "mdn_set_best", "mdn_set_sample", "ddpm_set", "ddpm_set_best_x8", "ibc_set",
        "settle_mse_set_comp", "settle_mdn_set_comp_x8", "settle_mdn_set_comp_x16", "settle_ddpm_set_comp_x4",
        "settle_mse_set_analytic", "settle_mdn_set_analytic_x8"])
    draws: int = 4                     # repeated draws per context for the class coverage of stochastic methods
    sigmas: List[float] = field(default_factory=lambda: [0.0, 0.05, 0.1, 0.2, 0.3])   # tie-break sensitivity
    sensitivity_k: int = 6
    examples: int = 4                  # contexts drawn in the example figure
    alignment_contexts: int = 100      # paths (contexts x starts) of K = sensitivity_k on which delta is measured
    sweep_contexts: int = 200          # contexts of K = sensitivity_k the compute sweep runs on
    pareto: SlalomPareto = field(default_factory=SlalomPareto)


@dataclass
class EvalSchema:
    runner: Any = None           # {_target_: settling.experiments.<name>.run, _partial_: true}
    name: str = "paper"
    device: str = "cpu"
    dtype: str = "float64"
    threads: Optional[int] = None
    tensorboard: bool = True
    contexts: ContextsConfig = field(default_factory=ContextsConfig)
    operator: OperatorConfig = field(default_factory=OperatorConfig)
    sweep: SweepConfig = field(default_factory=SweepConfig)
    ablations: bool = True
    figures: FiguresConfig = field(default_factory=FiguresConfig)
    bench: BenchConfig = field(default_factory=BenchConfig)
    proposal_ckpt: Optional[str] = None
    critic_ckpt: Optional[str] = None
    mdn_ckpt: Optional[str] = None       # the paper task's MDN, DDPM and IBC (train/train.py model=mdn|ddpm|ibc)
    ddpm_ckpt: Optional[str] = None
    ibc_ckpt: Optional[str] = None
    learned: LearnedConfig = field(default_factory=LearnedConfig)
    sensor: SensorConfig = field(default_factory=SensorConfig)
    semantic: SemanticConfig = field(default_factory=SemanticConfig)
    slalom: SlalomConfig = field(default_factory=SlalomConfig)


@dataclass
class TrainSchema:
    """What both training entry points share."""

    name: str = "train"
    seed: int = 0
    tensorboard: bool = True
    data: DataConfig = field(default_factory=DataConfig)
    model: Any = None            # {_target_: a class of settling.learning.models, its hyperparameters}
    trainer: TrainerConfig = field(default_factory=TrainerConfig)


@dataclass
class TrainProposalSchema(TrainSchema):
    name: str = "train_proposal"


@dataclass
class TrainCriticSchema(TrainSchema):
    name: str = "train_critic"
    critic: CriticLossConfig = field(default_factory=CriticLossConfig)
    operator: OperatorConfig = field(default_factory=OperatorConfig)  # for the settled-trajectory figures and mining


@dataclass
class TrainDemonstrationSchema(TrainSchema):
    """The MDN, the DDPM and IBC on the paper's task: fitted to the proposal's demonstrations."""

    loss: Dict[str, Any] = field(default_factory=dict)   # the loss's own settings (IBC's negatives)


def register_configs() -> None:
    cs = ConfigStore.instance()
    cs.store(name="eval_schema", node=EvalSchema)
    cs.store(name="train_proposal_schema", node=TrainProposalSchema)
    cs.store(name="train_critic_schema", node=TrainCriticSchema)
    cs.store(name="train_demonstration_schema", node=TrainDemonstrationSchema)

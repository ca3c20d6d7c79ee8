"""Training the learned proposal (squared loss) and the energy critic (margin loss, paper section 6).

``train_proposal(cfg, out_dir)`` and ``train_critic(cfg, out_dir)`` are what ``train/*.py`` call;
tests call them directly. Both share ``fit``: Adam, a progress bar, TensorBoard scalars and
figures, atomic ``checkpoints/last.pt`` (model, optimiser, step and sampler state, so
``trainer.resume=true`` continues bit-identically), and a hard stop on a non-finite loss that
keeps the last good checkpoint.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Callable, Optional

import torch
from hydra.utils import get_class, instantiate
from omegaconf import OmegaConf

from settling import plots
from settling.checkpoints import read_checkpoint, save_checkpoint
from settling.data import check_data_config, load_or_build, proposal_demonstrations, training_contexts
from settling.errors import ConfigError, TrainingError, require
from settling.learning.critic import margin_critic_objective
from settling.learning.losses import ranking_accuracy
from settling.learning.trainers import train_on_demonstrations
from settling.methods.settling import Settling, operator_config
from settling.resources import require_memory
from settling.states import make_state_space
from settling.tasks.geometric import (
    NOMINAL_CENTRES,
    ConditionalMean,
    GeometricContext,
    custom_contexts,
    is_valid,
)


@dataclass
class TrainerConfig:
    steps: int = 1500
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 0.0
    log_every: int = 50
    eval_every: int = 250
    figure_every: int = 750
    ckpt_every: int = 250
    resume: bool = False
    overwrite: bool = False      # replace an existing run in the same directory (else refused)
    progress: bool = True
    threads: Optional[int] = None


@dataclass
class CriticLossConfig:
    margin: float = 1.0
    energy_reg: float = 0.01     # + energy_reg * mean(E+^2 + E-^2): pins the arbitrary offset
    grad_reg: float = 0.1        # + grad_reg * mean |grad_s E(s+)|^2: flattens the valid basins, so minima sit inside them
    hard_negatives: bool = False  # mine negatives by settling the current critic (IBC-style)
    hard_every: int = 250
    hard_contexts: int = 256
    hard_fraction: float = 0.5   # share of negatives drawn from the mined pool once it exists


def check_trainer_config(t) -> None:
    for key in ("steps", "batch_size", "log_every", "eval_every", "figure_every", "ckpt_every"):
        require(getattr(t, key) >= 1, f"trainer.{key}", ">= 1", getattr(t, key))
    require(t.lr > 0, "trainer.lr", "> 0", t.lr)


def check_train_config(cfg) -> None:
    """Value checks of a training config, each naming its key (run before anything is built)."""
    check_data_config(cfg.data)
    check_trainer_config(cfg.trainer)
    m = cfg.model
    if m is not None:
        for key in ("hidden", "depth", "components"):
            if key in m:
                require(m[key] >= (0 if key == "depth" else 1), f"model.{key}", ">= 0" if key == "depth" else ">= 1",
                        m[key])
        # Activations of one batch: (batch x hidden) float32 per layer, forward and backward, a few copies.
        width = int(m.get("hidden", 128)) * max(1, int(m.get("depth", 3)))
        require_memory("trainer.batch_size", cfg.trainer.batch_size, cfg.trainer.batch_size * width * 4 * 8)
    if "critic" in cfg:
        c = cfg.critic
        require(c.margin > 0, "critic.margin", "> 0", c.margin)
        for key in ("energy_reg", "grad_reg"):
            require(c[key] >= 0, f"critic.{key}", ">= 0", c[key])
        require(0 <= c.hard_fraction <= 1, "critic.hard_fraction", "in [0, 1]", c.hard_fraction)
        for key in ("hard_every", "hard_contexts"):
            require(c[key] >= 1, f"critic.{key}", ">= 1", c[key])


RESUMABLE_KEYS = {"steps", "resume", "overwrite", "progress", "threads", "log_every", "eval_every", "figure_every",
                  "ckpt_every"}


def _config_changes(old: dict, new: dict) -> list[str]:
    """Keys whose values differ between a checkpoint's config and the current one (resume check)."""
    out = []
    for key in sorted(set(old) | set(new)):
        a, b = old.get(key), new.get(key)
        if key == "trainer" and isinstance(a, dict) and isinstance(b, dict):
            a = {k: v for k, v in a.items() if k not in RESUMABLE_KEYS}
            b = {k: v for k, v in b.items() if k not in RESUMABLE_KEYS}
        if a != b:
            out.append(f"{key}: {a!r} -> {b!r}" if not isinstance(a, dict) else
                       f"{key}." + ",".join(k for k in sorted(set(a) | set(b or {})) if a.get(k) != (b or {}).get(k)))
    return out


def _writer(out_dir: Path, enabled: bool):
    if not enabled:
        return None
    from torch.utils.tensorboard import SummaryWriter
    return SummaryWriter(str(out_dir / "tb"))


def _option(t, key: str, default):
    """``t.key`` for a trainer config that may predate ``key`` (a plain DictConfig, a dataclass)."""
    return t.get(key, default) if hasattr(t, "get") else getattr(t, key, default)


class _RunLock:
    """Holds ``out_dir/checkpoints/.lock`` (flock) for the whole run: a second training into the same
    directory is refused with one line instead of racing on its checkpoint."""

    def __init__(self, out_dir: Path):
        self.out_dir, self.path, self.fh = out_dir, out_dir / "checkpoints" / ".lock", None

    def __enter__(self):
        import os
        self.path.parent.mkdir(parents=True, exist_ok=True)
        try:
            import fcntl
        except ImportError:   # no flock on this platform: checkpoints still use per-process temp names
            return self
        self.fh = open(self.path, "a+")
        try:
            fcntl.flock(self.fh, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self.fh.seek(0)
            owner = self.fh.read().strip()
            self.fh.close()
            raise TrainingError(f"another training (pid {owner or '?'}) is running in {self.out_dir} and holds "
                                f"{self.path}; wait for it to finish or choose another hydra.run.dir") from None
        self.fh.seek(0)
        self.fh.truncate()
        self.fh.write(f"{os.getpid()}\n")
        self.fh.flush()
        return self

    def __exit__(self, *exc):
        if self.fh is not None:
            self.fh.close()   # closing releases the flock
        return False


def _checkpoint_step(ckpt: Path):
    try:
        return torch.load(ckpt, map_location="cpu", weights_only=False).get("meta", {}).get("step")
    except Exception:
        return None


def fit(model, batch_loss: Callable, cfg, out_dir: Path, *, evaluate: Callable, figures: Callable,
        meta: dict, extra_state: Optional[dict] = None) -> dict:
    """Generic loop. ``batch_loss(gen) -> (loss, logs)``; ``evaluate() -> logs``; ``figures() -> {name: Figure}``.

    ``extra_state``: the caller's mutable loop state (a dict); it is checkpointed and, on resume, updated in place.

    Refuses (one line each): an existing checkpoint without ``trainer.resume`` or ``trainer.overwrite``;
    a resume whose ``trainer.steps`` is below the checkpoint's step (a resume at exactly that step
    returns the run's metrics as they are); a second training running in the same directory. A
    non-finite loss or gradient stops with ``TrainingError`` saying which checkpoint, if any, is
    kept. SIGINT finishes the current step, saves a checkpoint and raises ``Interrupted``.
    """
    import signal
    import threading

    from tqdm.auto import tqdm

    from settling.checkpoints import CheckpointError
    from settling.errors import Interrupted
    from settling.io import write_json
    t = cfg.trainer
    check_trainer_config(t)
    resume, overwrite = bool(t.resume), bool(_option(t, "overwrite", False))
    if resume and overwrite:
        raise ConfigError("trainer.resume=true and trainer.overwrite=true contradict each other: pass one of them")
    if t.threads:
        torch.set_num_threads(int(t.threads))
    out_dir = Path(out_dir)
    ckpt = out_dir / "checkpoints" / "last.pt"
    metrics_path = out_dir / "train_metrics.json"
    with _RunLock(out_dir):
        if not resume and (ckpt.exists() or metrics_path.exists()):
            if not overwrite:
                what = ckpt if ckpt.exists() else metrics_path
                at = _checkpoint_step(ckpt) if ckpt.exists() else None
                raise ConfigError(f"{what} already exists{'' if at is None else f' (step {at})'}; pass trainer.resume=true "
                                  f"to continue that run, trainer.overwrite=true to replace it, or another hydra.run.dir")
            print(f"{model.kind}: trainer.overwrite=true, replacing the run in {out_dir}")
            if metrics_path.exists():
                metrics_path.unlink()   # a stale train_metrics.json must not outlive its checkpoint
        torch.manual_seed(cfg.seed)
        gen = torch.Generator().manual_seed(cfg.seed)
        opt = torch.optim.Adam(model.parameters(), lr=t.lr, weight_decay=t.weight_decay)
        step, saved, last_loss = 0, None, None   # saved: the step of the checkpoint on disk from this run
        config = OmegaConf.to_container(cfg, resolve=True)
        if resume:
            if not ckpt.exists():
                raise ConfigError(f"trainer.resume=true but there is no checkpoint at {ckpt}; "
                                  f"point hydra.run.dir at the run to continue")
            payload = read_checkpoint(ckpt, model.kind)
            changed = _config_changes(payload["config"], config)
            if changed:
                raise ConfigError(f"trainer.resume=true but {ckpt} was trained with a different config: "
                                  + "; ".join(changed) + " (only trainer.steps, trainer.resume, trainer.progress, "
                                  "trainer.threads and the logging intervals may change on resume)")
            tr = payload.get("trainer")
            if not isinstance(tr, dict) or not {"optimizer", "generator", "torch_rng", "step"} <= set(tr):
                raise CheckpointError(f"{ckpt} holds no training state to resume from; "
                                      f"train afresh with trainer.overwrite=true")
            if t.steps < tr["step"]:
                raise ConfigError(f"trainer.steps={t.steps} is below the step of {ckpt} ({tr['step']}); resume with "
                                  f"trainer.steps>={tr['step']} (the run and its train_metrics.json are left as they are)")
            if t.steps == tr["step"] and metrics_path.exists():
                try:
                    done = json.loads(metrics_path.read_text())
                except ValueError:
                    done = None
                if isinstance(done, dict) and done.get("steps") == tr["step"]:
                    print(f"{model.kind}: already trained to step {tr['step']} ({ckpt}); {metrics_path} left as it is")
                    return done
            model.load_state_dict(payload["state_dict"])
            opt.load_state_dict(tr["optimizer"])
            gen.set_state(tr["generator"])
            torch.set_rng_state(tr["torch_rng"])
            step = saved = tr["step"]
            last_loss = tr.get("loss")
            if extra_state is not None:
                extra_state.update(tr.get("extra") or {})
        first_due = min(t.steps, (step // t.ckpt_every + 1) * t.ckpt_every)

        def save(final=False):
            nonlocal saved
            save_checkpoint(ckpt, model, config, {**meta, "step": step, "final": final},
                            {"optimizer": opt.state_dict(), "generator": gen.get_state(),
                             "torch_rng": torch.get_rng_state(), "step": step, "extra": extra_state, "loss": last_loss})
            saved = step

        def kept() -> str:
            if saved is not None:
                return f"the last good checkpoint (step {saved}) is kept at {ckpt}"
            if ckpt.exists():
                return f"this run wrote no checkpoint yet; {ckpt} still holds the run trainer.overwrite=true was to replace"
            return f"no checkpoint was written (the first was due at step {first_due})"

        writer = _writer(out_dir, cfg.tensorboard)
        history, loss = {}, None
        t0 = time.perf_counter()
        bar = tqdm(total=t.steps, initial=step, desc=f"train {model.kind}", disable=not t.progress, leave=False)
        interrupts = []

        def on_sigint(signum, frame):
            interrupts.append(step)
            if len(interrupts) > 1:   # a second Ctrl-C: stop now, mid-step
                raise KeyboardInterrupt

        main = threading.current_thread() is threading.main_thread()
        previous = signal.signal(signal.SIGINT, on_sigint) if main else None
        try:
            while step < t.steps:
                if interrupts:   # at a step boundary: the state is exactly that of `step` steps
                    save()
                    raise Interrupted(f"{model.kind} training interrupted at step {step}; checkpoint saved at {ckpt}; "
                                      f"resume with trainer.resume=true hydra.run.dir={out_dir}")
                model.train()
                loss, logs = batch_loss(gen)
                if not torch.isfinite(loss):
                    raise TrainingError(f"{model.kind} loss became {loss.item()} at step {step}; stopped; {kept()}")
                opt.zero_grad(set_to_none=True)
                loss.backward()
                gnorm = torch.nn.utils.clip_grad_norm_(model.parameters(), float("inf"))
                if not torch.isfinite(gnorm):
                    raise TrainingError(f"{model.kind} gradient became non-finite at step {step}; stopped; {kept()}")
                opt.step()
                step += 1
                last_loss = float(loss.item())
                bar.update(1)
                if writer is not None and (step % t.log_every == 0 or step == t.steps):
                    writer.add_scalar("train/loss", loss.item(), step)
                    writer.add_scalar("train/grad_norm", gnorm.item(), step)
                    for k, v in logs.items():
                        writer.add_scalar(f"train/{k}", float(v), step)
                if step % t.eval_every == 0 or step == t.steps:
                    model.eval()
                    history = evaluate()
                    bar.set_postfix({k: f"{v:.3g}" for k, v in history.items()})
                    if writer is not None:
                        for k, v in history.items():
                            writer.add_scalar(f"heldout/{k}", v, step)
                if writer is not None and (step % t.figure_every == 0 or step == t.steps):
                    model.eval()
                    for name, fig in figures().items():
                        writer.add_figure(f"figures/{name}", fig, step)
                if step % t.ckpt_every == 0 or step == t.steps:
                    save(final=step == t.steps)
        except KeyboardInterrupt:
            raise Interrupted(f"{model.kind} training interrupted during step {step + 1}; {kept()}; "
                              f"resume with trainer.resume=true hydra.run.dir={out_dir}") from None
        finally:
            if main:
                signal.signal(signal.SIGINT, previous)
            bar.close()
            if writer is not None:
                writer.close()
        if not history:   # resumed at its final step: nothing ran, so evaluate the checkpoint once
            model.eval()
            history = evaluate()
        seconds = time.perf_counter() - t0
        result = {"kind": model.kind, "steps": step, "train_seconds": seconds, "final_loss": last_loss,
                  "heldout": history, "checkpoint": str(ckpt), **{k: v for k, v in meta.items() if k != "data_spec"}}
        write_json(metrics_path, result)
    print(f"{model.kind}: {step} steps in {seconds:.1f} s, held-out {history}; checkpoint {ckpt}")
    return result


# --- proposal ------------------------------------------------------------------------------------
def train_proposal(cfg, out_dir) -> dict:
    check_train_config(cfg)
    data = load_or_build(cfg.data, "proposal")
    torch.manual_seed(cfg.seed)   # the initial weights depend on the seed alone, not on earlier draws
    model = instantiate(cfg.model, state=cfg.data.state)
    tr, ho = data["train"], data["heldout"]
    feats, targets = tr["features"].float(), tr["targets"].float()
    target_mean = targets.mean(0)

    def batch_loss(gen):
        idx = torch.randint(0, len(feats), (cfg.trainer.batch_size,), generator=gen)
        pred = model(feats[idx])
        return (pred - targets[idx]).pow(2).sum(1).mean(), {}

    def evaluate():
        with torch.no_grad():
            f = (ho or tr)["features"].float()
            pred = model(f)
            out = {"mse": float((pred - (ho or tr)["targets"].float()).pow(2).sum(1).mean()),
                   # The analytic conditional mean of the two designated modes, in state space.
                   "dist_to_conditional_mean": float((pred - target_mean).norm(dim=1).mean())}
        return out

    def figures():
        ctx = training_contexts(cfg.data, 6)
        with torch.no_grad():
            paths = model.space.decode(model(ctx.features().float()).double())
        return {"proposal_paths": plots.context_grid(ctx, {"mlp proposal": paths})}

    return fit(model, batch_loss, cfg, Path(out_dir), evaluate=evaluate, figures=figures,
               meta={"kind": "proposal", "state": cfg.data.state, "state_dim": model.state_dim})


# --- critic --------------------------------------------------------------------------------------
def train_critic(cfg, out_dir) -> dict:
    check_train_config(cfg)
    lc = cfg.critic
    data = load_or_build(cfg.data, "critic")
    torch.manual_seed(cfg.seed)   # the initial weights depend on the seed alone, not on earlier draws
    model = instantiate(cfg.model, state=cfg.data.state)
    tr, ho = data["train"], data["heldout"]

    def mine(critic, idx, gen):
        ctx = _train_ctx(tr, idx)
        # The same Settling method as at evaluation, its tie-break drawn from the training generator.
        op = replace(operator_config(cfg), tie_break="generator")
        out = Settling(_space(cfg), ConditionalMean(_space(cfg)), critic, op)(ctx, gen)
        return out.info["state"], ~is_valid(out.paths, ctx)

    batch_loss, hard = margin_critic_objective(model, tr, lc, cfg.trainer.batch_size, mine, slot="first")

    def evaluate():
        return {"ranking_accuracy": ranking_accuracy(model, ho or tr)}

    def figures():
        space = _space(cfg)
        nominal = custom_contexts([NOMINAL_CENTRES])
        ctx = _train_ctx(tr, torch.arange(6))
        op = replace(operator_config(cfg), tie_break="generator")
        wp = Settling(space, ConditionalMean(space), model, op)(ctx, torch.Generator().manual_seed(0)).paths
        return {"landscape": plots.landscape_slices({"critic": model}, nominal, space),
                "settled_under_critic": plots.context_grid(ctx, {"settled (critic)": wp.detach()})}

    return fit(model, batch_loss, cfg, Path(out_dir), evaluate=evaluate, figures=figures, extra_state=hard,
               meta={"kind": "critic", "state": cfg.data.state, "state_dim": model.state_dim,
                     "dropped_contexts": tr["dropped_contexts"],
                     "candidate_valid_fraction": tr["candidate_valid_fraction"]})


def _space(cfg):
    return make_state_space(cfg.data.state)


def _train_ctx(split: dict, idx: torch.Tensor):
    return GeometricContext(split["centres"][idx].double(), -(1 + idx).to(torch.int64))


# --- the MDN, the DDPM and IBC on the paper's task -------------------------------------------------------
def train_demonstration_model(cfg, out_dir) -> dict:
    """Fit ``cfg.model`` (an MDN, a DDPM or an IBC energy) to the proposal's demonstrations."""
    check_train_config(cfg)
    tr, ho = proposal_demonstrations(cfg.data)
    m = OmegaConf.create({"batch_size": cfg.trainer.batch_size, **OmegaConf.to_container(cfg.loss, resolve=True)})
    _, result = train_on_demonstrations(lambda: instantiate(cfg.model, state=cfg.data.state), tr, ho, m, cfg.seed,
                                        cfg, out_dir, {"state": cfg.data.state}, fit=fit)
    return result


def train(cfg, out_dir) -> dict:
    """Train whichever model ``cfg.model`` names: the one function behind every training entry point."""
    kind = getattr(get_class(cfg.model._target_), "kind", None)
    if kind == "proposal":
        return train_proposal(cfg, out_dir)
    if kind == "critic":
        return train_critic(cfg, out_dir)
    return train_demonstration_model(cfg, out_dir)

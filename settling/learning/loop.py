"""The one training loop: ``fit(model, batch_loss, trainer, out_dir, ...)``, for every model and task.

Adam, a progress bar, TensorBoard scalars and figures, atomic ``checkpoints/last.pt`` (model,
optimiser, step, sampler and caller state, so ``trainer.resume=true`` continues bit-identically),
a lock against a second training in the same directory, and a hard stop on a non-finite loss
that says which checkpoint, if any, is kept. Ctrl-C saves at the step boundary.
"""
from __future__ import annotations

import json
import signal
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Optional

import torch

from settling.errors import CheckpointError, ConfigError, Interrupted, TrainingError, require
from settling.io import DirectoryLock, write_json
from settling.learning.checkpoints import load_data, read_checkpoint, save_checkpoint
from settling.logs import get_logger
from settling.progress import progress

log = get_logger(__name__)


@dataclass
class TrainerConfig:
    """How a model is trained: Adam on ``batch_size`` draws for ``steps`` steps, and how it is logged."""

    steps: int = 1500            # training steps (Adam updates)
    batch_size: int = 256        # draws per step
    lr: float = 1e-3             # Adam's step size
    weight_decay: float = 0.0   # Adam's weight decay
    log_every: int = 50          # steps between two TensorBoard points of the loss
    eval_every: int = 250        # steps between two held-out scores
    figure_every: int = 750      # steps between two TensorBoard figures (where the task draws any)
    ckpt_every: int = 250        # steps between two checkpoints
    resume: bool = False         # continue the run in the same directory from its checkpoint
    overwrite: bool = False      # replace an existing run in the same directory (else refused)
    progress: bool = True        # a progress bar
    tensorboard: bool = True     # TensorBoard curves of the training, in <run>/tb
    # One thread by default: the result then does not depend on the machine's core count (another thread
    # count picks other BLAS kernels, so other bits), and on a shared 2-core machine one thread trained
    # 3-20x faster than two. null: torch's default. The caller's thread count is restored afterwards.
    threads: Optional[int] = 1   # torch threads while training (null: torch's default)

    def __post_init__(self):
        for key in ("steps", "batch_size", "log_every", "eval_every", "figure_every", "ckpt_every"):
            require(isinstance(getattr(self, key), int) and getattr(self, key) >= 1, key, "an integer >= 1",
                    getattr(self, key))
        require(self.lr > 0, "lr", "> 0", self.lr)
        require(self.weight_decay >= 0, "weight_decay", ">= 0", self.weight_decay)
        require(self.threads is None or self.threads >= 1, "threads", "null or >= 1", self.threads)
        require(not (self.resume and self.overwrite), "resume",
                "false when overwrite=true (they contradict each other: pass one of them)", self.resume)


# What may change between a run and its resume, and what does not change the weights (so is not part of a
# model's reuse key): the number of steps only for resume, the rest for both.
LOGGING_KEYS = ("resume", "overwrite", "progress", "threads", "log_every", "eval_every", "figure_every", "ckpt_every",
                "tensorboard")
RESUMABLE_KEYS = {"steps", *LOGGING_KEYS}


def config_changes(old: dict, new: dict) -> list[str]:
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


def _run_lock(out_dir: Path, dir_key: str = "hydra.run.dir") -> DirectoryLock:
    """Holds ``out_dir/checkpoints/.lock`` for the whole run: a second training into the same directory is refused
    with one line instead of racing on its checkpoint."""
    return DirectoryLock(out_dir / "checkpoints", f"another training (pid {{pid}}) is running in {out_dir} and holds "
                                                  f"{out_dir / 'checkpoints' / '.lock'}; wait for it to finish or "
                                                  f"choose another {dir_key}", TrainingError)


def _checkpoint_step(ckpt: Path):
    try:
        return load_data(ckpt).get("meta", {}).get("step")
    except Exception:
        return None


def fit(model, batch_loss, trainer: TrainerConfig, out_dir: Path, **kw) -> dict:
    """``_fit`` at ``trainer.threads`` torch threads, restoring the caller's thread count after."""
    before = torch.get_num_threads()
    try:
        if trainer.threads:
            torch.set_num_threads(int(trainer.threads))
        return _fit(model, batch_loss, trainer, out_dir, **kw)
    finally:
        torch.set_num_threads(before)


def _fit(model, batch_loss: Callable, t: TrainerConfig, out_dir: Path, *, seed: int, name: str, record: dict,
         model_config: dict, evaluate: Callable, figures: Callable, meta: dict,
         extra_state: Optional[dict] = None, dir_key: str = "hydra.run.dir") -> dict:
    """Generic loop. ``batch_loss(gen) -> (loss, logs)`` (a log value that is a tensor of several numbers becomes a
    TensorBoard histogram); ``evaluate() -> logs``; ``figures() -> {name: Figure}``.

    ``extra_state``: the caller's mutable loop state (a dict); it is checkpointed and, on resume, updated in place.
    ``record`` is what the model depends on (the checkpoint's ``config``, compared on resume and reuse);
    ``model_config`` rebuilds it; ``name`` names it in messages.

    Refuses (one line each): an existing checkpoint without ``trainer.resume`` or ``trainer.overwrite``;
    a resume whose ``trainer.steps`` is below the checkpoint's step (a resume at exactly that step
    returns the run's metrics as they are); a second training running in the same directory. A
    non-finite loss or gradient stops with ``TrainingError`` saying which checkpoint, if any, is
    kept. SIGINT finishes the current step, saves a checkpoint and raises ``Interrupted``.
    """
    resume, overwrite = bool(t.resume), bool(t.overwrite)
    out_dir = Path(out_dir)
    ckpt = out_dir / "checkpoints" / "last.pt"
    metrics_path = out_dir / "train_metrics.json"
    resume_hint = (f"resume with trainer.resume=true hydra.run.dir={out_dir}" if dir_key == "hydra.run.dir" else
                   f"rerun the same command to resume it (the unfinished run in {out_dir} is continued)")
    with _run_lock(out_dir, dir_key):
        if not resume and (ckpt.exists() or metrics_path.exists()):
            if not overwrite:
                what = ckpt if ckpt.exists() else metrics_path
                at = _checkpoint_step(ckpt) if ckpt.exists() else None
                raise ConfigError(f"{what} already exists{'' if at is None else f' (step {at})'}; pass trainer.resume=true "
                                  f"to continue that run, trainer.overwrite=true to replace it, or another {dir_key}")
            log.info("%s: trainer.overwrite=true, replacing the run in %s", name, out_dir)
            if metrics_path.exists():
                metrics_path.unlink()   # a stale train_metrics.json must not outlive its checkpoint
        torch.manual_seed(seed)
        gen = torch.Generator().manual_seed(seed)
        opt = torch.optim.Adam(model.parameters(), lr=t.lr, weight_decay=t.weight_decay)
        step, saved, last_loss = 0, None, None   # saved: the step of the checkpoint on disk from this run
        config = record
        if resume:
            if not ckpt.exists():
                raise ConfigError(f"trainer.resume=true but there is no checkpoint at {ckpt}; "
                                  f"point hydra.run.dir at the run to continue")
            payload = read_checkpoint(ckpt)
            changed = config_changes(payload["config"], config)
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
                    log.info("%s: already trained to step %s (%s); %s left as it is", name, tr["step"], ckpt,
                             metrics_path)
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
            save_checkpoint(ckpt, model, model_config, config, {**meta, "step": step, "final": final},
                            {"optimizer": opt.state_dict(), "generator": gen.get_state(),
                             "torch_rng": torch.get_rng_state(), "step": step, "extra": extra_state, "loss": last_loss})
            saved = step

        def kept() -> str:
            if saved is not None:
                return f"the last good checkpoint (step {saved}) is kept at {ckpt}"
            if ckpt.exists():
                return f"this run wrote no checkpoint yet; {ckpt} still holds the run trainer.overwrite=true was to replace"
            return f"no checkpoint was written (the first was due at step {first_due})"

        writer = _writer(out_dir, t.tensorboard)
        history, loss = {}, None
        t0 = time.perf_counter()
        bar = progress(total=t.steps, initial=step, desc=f"train {name}", disable=not t.progress, leave=False)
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
                    raise Interrupted(f"{name} training interrupted at step {step}; checkpoint saved at {ckpt}; "
                                      f"{resume_hint}")
                model.train()
                loss, logs = batch_loss(gen)
                if not torch.isfinite(loss):
                    raise TrainingError(f"{name} loss became {loss.item()} at step {step}; stopped; {kept()}")
                opt.zero_grad(set_to_none=True)
                loss.backward()
                gnorm = torch.nn.utils.clip_grad_norm_(model.parameters(), float("inf"))
                if not torch.isfinite(gnorm):
                    raise TrainingError(f"{name} gradient became non-finite at step {step}; stopped; {kept()}")
                opt.step()
                step += 1
                last_loss = float(loss.item())
                bar.update(1)
                if writer is not None and (step % t.log_every == 0 or step == t.steps):
                    writer.add_scalar("train/loss", loss.item(), step)
                    writer.add_scalar("train/grad_norm", gnorm.item(), step)
                    for k, v in logs.items():   # a tensor of several values is logged as a histogram
                        if torch.is_tensor(v) and v.numel() > 1:
                            writer.add_histogram(f"train/{k}", v.detach().float().cpu(), step)
                        else:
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
            raise Interrupted(f"{name} training interrupted during step {step + 1}; {kept()}; {resume_hint}") from None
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
        result = {"model": name, "class": type(model).__name__, "steps": step, "final_loss": last_loss,
                  "heldout": history, "checkpoint": str(ckpt), **meta, "timing": {"train_s": seconds}}
        write_json(metrics_path, result)
    log.info("%s: %d steps in %.1f s, held-out %s; checkpoint %s", name, step, seconds, history, ckpt)
    return result


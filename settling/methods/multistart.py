"""Multi-start Settling: several draws of a mode-preserving sampler per context, each settled, one kept.

``pick_start`` is the one selection rule (the lowest final energy, or the learned scores ``select`` names, among
the starts a verdict calls feasible where there is one); ``MultiStartSettling`` draws, settles (in rounds where a
verdict says more starts are needed) and picks. ``DrawCache`` lets methods that draw the same stream share their starts.
"""
from __future__ import annotations

import hashlib
import inspect
from collections import OrderedDict
from dataclasses import fields, is_dataclass, replace
from typing import Callable, Optional

import torch

from settling.errors import ConfigError
from settling.methods.base import Method, MethodOutput
from settling.methods.settling import Settling, is_learned
from settling.operator import SettleStats
from settling.states import StateSpace


def _takes(sampler, keyword: str) -> bool:
    return keyword in inspect.signature(sampler.sample).parameters


def grades(verdict: torch.Tensor) -> torch.Tensor:
    """A verdict as grades: a bool verdict's feasible starts 0 and the others +inf; grades (floats, lower is
    better, +inf: infeasible) as they are."""
    if verdict.dtype == torch.bool:
        return torch.where(verdict, 0.0, float("inf"))
    if not verdict.is_floating_point():
        raise ConfigError(f"a verdict returns bools or float grades (0 best, inf infeasible), got {verdict.dtype}")
    return verdict


def pick_start(energy: torch.Tensor, free: Optional[torch.Tensor] = None, keys: Optional[list] = None) -> torch.Tensor:
    """(B,) the start kept per context from final energies (B, N) (inf: diverged). The starts rank by ``keys``
    ((B, N) learned scores compared in turn, a tie on one falling to the next; default: the energy alone), then by
    draw order. A diverged start never beats one that is not. With ``free`` (B, N), a verdict (bools, or grades:
    ``grades``), only the starts of the best feasible grade compete (a diverged start is never feasible), and all
    of them where none is feasible."""
    alive = torch.isfinite(energy)
    mask = alive | ~alive.any(1, keepdim=True)
    if free is not None:
        grade = torch.where(alive, grades(free).to(energy), float("inf"))
        best = grade.min(1, keepdim=True).values
        mask = torch.where(torch.isfinite(best), grade == best, mask)
    for key in [energy] if keys is None else keys:
        k = torch.where(mask, key.to(energy), float("inf"))
        best = k.min(1, keepdim=True).values
        mask = mask & ((k == best) | ~torch.isfinite(best))
    return mask.to(torch.int32).argmax(1)           # the first start still in the running


def _digest(value, h=None) -> bytes:
    """SHA-256 of ``value`` by content: tensors by dtype, shape and bytes (never their repr, which elides the
    middle of a large tensor), dataclasses (a task's contexts) field by field, containers item by item; any other
    object is a TypeError rather than a guess."""
    top, h = h is None, h or hashlib.sha256()
    if isinstance(value, torch.Tensor):
        h.update(repr((value.dtype, tuple(value.shape))).encode())
        h.update(value.detach().cpu().contiguous().numpy().tobytes())
    elif is_dataclass(value):
        h.update(type(value).__qualname__.encode())
        for f in fields(value):
            _digest((f.name, getattr(value, f.name)), h)
    elif isinstance(value, (list, tuple)):
        h.update(f"{type(value).__name__}{len(value)}".encode())
        for part in value:
            _digest(part, h)
    elif isinstance(value, dict):
        _digest(sorted(value.items(), key=lambda item: str(item[0])), h)
    elif value is None or isinstance(value, (bool, int, float, str)):
        h.update(repr(value).encode())
    else:
        raise TypeError(f"DrawCache cannot key a draw on a {type(value).__name__}")
    return h.digest() if top else b""


class DrawCache:
    """A sampler's draws already made, by (sampler, generator state, contexts, keywords): a second method that
    draws the same stream on the same contexts gets the same starts, and the generator's state after them,
    without sampling again. The same inputs give the same draws, so a hit changes no number, only the time (a
    method still counts the draws' network evaluations). Holds the last ``size`` draws."""

    def __init__(self, size: int = 4):
        self.size, self.entries, self.hits = int(size), OrderedDict(), 0

    def sample(self, sampler, rep, generator, kw: dict):
        if generator is None:
            return sampler.sample(rep, generator, **kw)
        key = _digest([id(sampler), generator.get_state(), rep, kw])
        entry = self.entries.get(key)       # the entry holds its sampler, so that sampler's id stays its own
        if entry is None:
            s0, evals = sampler.sample(rep, generator, **kw)
            entry = self.entries[key] = (sampler, s0, evals, generator.get_state())
            while len(self.entries) > self.size:
                self.entries.popitem(last=False)
        else:
            self.hits += 1
            generator.set_state(entry[3])
            self.entries.move_to_end(key)
        return entry[1].clone(), entry[2]


SCORES = ("energy", "max_term")      # the learned scores a multi-start can select by (``select``)


def check_select(select, scorer=None, whose: str = "") -> tuple:
    """``select`` as a tuple, refused unless it is a non-empty list of ``SCORES`` and (given ``scorer``, the
    energy that scores the candidates) the scorer offers every score it names beside the energy."""
    if isinstance(select, str) or not select or any(n not in SCORES for n in select):
        raise ConfigError(f"select must be a non-empty list of the scores {list(SCORES)}, got {select!r}")
    for n in select:
        if scorer is not None and n != "energy" and not hasattr(scorer, n):
            raise ConfigError(f"select: {n} needs a constraint that is a sum of terms with a {n}() (the "
                              f"compositional critics, the barrier, the Panda's sphere energy), got "
                              f"{whose + ' ' if whose else ''}{type(scorer).__name__}")
    return tuple(str(n) for n in select)


class MultiStartSettling(Method):
    """Settling from ``starts`` samples of a mode-preserving model per context, the one ``select`` ranks first kept.

    The sampler (an MDN or a DDPM: ``proposal.sample(context, generator[, steps])``) draws ``starts``
    initial states per context; all of them are settled in one batch on the same energy (the
    constraint, plus the anchor when ``lam_anchor > 0``), and the one whose final energy is lowest
    (or that ``select`` ranks first) is returned. No validity oracle is used. With ``operator.steps = 0``
    nothing moves: this is best-of-N selection of the sampler's draws by the energy (the baselines' best-of-N).

    ``verdict`` (optional): a model's prediction of which settled states are feasible,
    ``verdict(states, contexts) -> (M,)`` bools, or float grades (0 best, +inf infeasible), such as the
    geometry an energy is built on. Then the lowest energy among the starts of the best feasible grade is
    returned (the lowest of all where it predicts none feasible), as trajectory optimisers choose among
    restarts by their own collision model.

    ``rounds`` (with a verdict): the contexts where the verdict grades none of a round's starts 0 (a bool
    verdict: calls none feasible) draw and settle ``starts`` more, up to ``rounds`` rounds, so compute goes
    where the first starts failed.
    The pick is over every start settled. A recorded run (``record=True``, the diagnostics) settles one round.
    ``select``: the learned scores that rank the settled starts, compared in turn (``pick_start``): ``energy``, the
    final energy (the default), and ``max_term``, the constraint's largest single term (an energy that is a sum of
    terms, one per constraint, such as the compositional critic's pair potentials or an obstacle barrier's: a path
    is valid only if every term is, so its worst term ranks it). ``info['scores']`` holds each score the
    constraint offers, for every start, so a run can report what each rule would have picked.
    ``sample_temperature`` (an MDN's): its draws at that multiple of its scale (0: the drawn component's mean).
    ``proposal`` may be a list of samplers: each draws ``starts`` per context in every round (``draw``), and
    ``sample_temperature`` and ``sample_steps`` go to the samplers that take them.

    Network evaluations per context: the mean number of starts settled x (the sampler's + steps on a
    learned energy + 1 for the final energy that selects). ``info['all_paths']`` (B, starts x rounds, N, 2),
    ``info['all_diverged']`` and ``info['ran']`` (which starts were settled; the others are NaN and count as
    diverged) hold every start, for coverage and oracle diagnostics; ``info['all_starts']`` the same starts'
    states before settling, and ``info['picked']`` the index of the start returned.
    """

    stochastic = True

    def __init__(self, space: StateSpace, proposal, constraint, cfg, *, starts: int = 8, rounds: int = 1,
                 sample_steps: Optional[int] = None, verdict: Optional[Callable] = None,
                 sample_temperature: Optional[float] = None, step_hook: Optional[Callable] = None,
                 record: bool = False, select=("energy",)):
        for key, value in (("starts", starts), ("rounds", rounds)):
            if not isinstance(value, int) or isinstance(value, bool) or value < 1:
                raise ConfigError(f"{key} must be an integer >= 1, got {value!r}")
        samplers = list(proposal) if isinstance(proposal, (list, tuple)) else [proposal]
        for sampler in samplers or [None]:
            if not hasattr(sampler, "sample"):
                raise ConfigError("a multi-start proposal must be a sampler (an MDN or a DDPM) or a list of them, "
                                  f"got {type(sampler).__name__}")
        if constraint is None:
            raise ConfigError("multi-start Settling selects by the energy: it needs a constraint")
        if verdict is not None and not callable(verdict):
            raise ConfigError(f"verdict must name a callable component (states, contexts) -> bool, got "
                              f"{type(verdict).__name__}")
        if rounds > 1 and verdict is None:
            raise ConfigError(f"rounds={rounds} needs a verdict: a context draws more starts where the verdict "
                              "calls none of its starts feasible")
        if sample_temperature is not None and (
                not any(_takes(s, "temperature") for s in samplers) or sample_temperature < 0):
            raise ConfigError(f"sample_temperature must be >= 0 for a sampler whose sample() takes a temperature (an "
                              f"MDN), got {sample_temperature!r} for {[type(s).__name__ for s in samplers]}")
        if sample_steps is not None and not any(_takes(s, "steps") for s in samplers):
            raise ConfigError(f"sample_steps is set ({sample_steps!r}) but no sampler's sample() takes steps "
                              f"({[type(s).__name__ for s in samplers]})")
        self.select = check_select(select, constraint)
        self.verdict, self.rounds, self.sample_temperature = verdict, int(rounds), sample_temperature
        self.space, self.sampler, self.samplers = space, proposal, samplers
        self.starts, self.sample_steps = int(starts), sample_steps
        self.draw_cache: Optional[DrawCache] = None      # shared with the experiment's other methods (Components)
        self.scorer = constraint    # whose learned scores rank the starts (an experiment may set its own grid)
        self.settling = Settling(space, samplers[0], constraint, cfg, step_hook=step_hook, record=record)
        self.cfg = self.settling.cfg

    @property
    def per_round(self) -> int:
        """Starts settled per context in one round: ``starts`` from each sampler."""
        return self.starts * len(self.samplers)

    @property
    def constraint(self):
        return self.settling.constraint

    def variant(self, *, starts: Optional[int] = None, sample_steps: Optional[int] = None,
                step_hook: Optional[Callable] = None, record: bool = False, **operator):
        other = MultiStartSettling(self.space, self.sampler, self.settling.constraint, replace(self.cfg, **operator),
                                   starts=self.starts if starts is None else starts, rounds=self.rounds,
                                   sample_steps=self.sample_steps if sample_steps is None else sample_steps,
                                   verdict=self.verdict, sample_temperature=self.sample_temperature,
                                   step_hook=step_hook, record=record, select=self.select)
        other.draw_cache, other.scorer = self.draw_cache, self.scorer
        return other

    def compute_curve(self, sweep) -> list:
        """Over its starts at its steps, its steps at its starts, and the small (starts, steps) pairs; best-of-N
        selection (no steps) over its starts only. Sorted by network evaluations by the caller."""
        more = {"rounds": self.rounds} if self.rounds > 1 else {}
        if self.cfg.steps == 0:
            return [({"starts": n, **more}, self.variant(starts=n)) for n in sweep.starts]
        steps = self.cfg.steps
        points = [({"starts": n, "steps": steps, **more}, self.variant(starts=n)) for n in sweep.starts]
        for f in sweep.settle_fractions:
            n_steps = max(1, int(round(steps * f)))
            if n_steps != steps:
                points.append(({"starts": self.starts, "steps": n_steps, **more}, self.variant(steps=n_steps)))
        points += [({"starts": n, "steps": s, **more}, self.variant(starts=n, steps=s)) for n, s in sweep.small]
        return points

    def draw(self, context, generator, first: int = 0):
        """(b x starts x samplers, D) initial states, per context its ``starts`` draws of each sampler in turn, and
        the network evaluations per start. A sampler whose sample() takes ``index`` gets each draw's number,
        ``first`` onward (an ordered sampler, such as the nearest demonstrations, then gives its next ones)."""
        b, N = len(context), self.starts
        rep = context[torch.arange(b, device=context.device).repeat_interleave(N)]
        parts, evals = [], 0.0
        for sampler in self.samplers:
            kw = {} if self.sample_steps is None or not _takes(sampler, "steps") else {"steps": int(self.sample_steps)}
            if self.sample_temperature is not None and _takes(sampler, "temperature"):
                kw["temperature"] = float(self.sample_temperature)
            if _takes(sampler, "index"):
                kw["index"] = (first + torch.arange(N)).repeat(b)
            with torch.no_grad():
                s0, e = (sampler.sample(rep, generator, **kw) if self.draw_cache is None
                         else self.draw_cache.sample(sampler, rep, generator, kw))
            parts.append(s0.to(context.dtype).reshape(b, N, -1))
            evals += float(e) / len(self.samplers)
        return torch.cat(parts, 1).flatten(0, 1), evals

    def settle_round(self, context, generator, first: int = 0) -> dict:
        """``starts`` draws per context of each sampler, settled in one batch: per context (b, starts x samplers)
        final energies (inf where diverged), the verdict (or None), and the settled states, paths and initial
        states."""
        b, N = len(context), self.per_round
        rep = context[torch.arange(b, device=context.device).repeat_interleave(N)]
        s0, sampler_evals = self.draw(context, generator, first)
        out = self.settling.relax(s0, rep, generator, proposal_evals=sampler_evals)
        final = out.info["stats"].energy[:, -1].clone()
        final[out.diverged | ~torch.isfinite(final)] = float("inf")
        free = None
        if self.verdict is not None:
            with torch.no_grad():
                free = grades(torch.as_tensor(self.verdict(out.info["state"], rep), device=final.device)).reshape(b, N)
        part = {k: v.reshape(b, N) for k, v in self.scores(out.info["state"], rep, final).items() if k != "energy"}
        return {**part, "out": out, "energy": final.reshape(b, N), "free": free, "rep": rep,
                "state": out.info["state"].reshape(b, N, -1), "start": s0.reshape(b, N, -1),
                "paths": out.paths.reshape(b, N, *out.paths.shape[1:]), "diverged": out.diverged.reshape(b, N)}

    def scores(self, state, rep, energy) -> dict:
        """(M,) each learned score of ``SCORES`` the constraint offers for settled states (M, D) in their contexts,
        ``energy`` (M,) their final energies (inf: diverged, which every score then is too)."""
        out, scorer = {"energy": energy}, self.scorer
        if hasattr(scorer, "max_term"):
            safe = torch.where(torch.isfinite(state).all(-1, keepdim=True), state, torch.zeros_like(state))
            with torch.no_grad():
                term = scorer.max_term(safe, rep).to(energy)
            out["max_term"] = torch.where(torch.isfinite(energy), term, float("inf"))
        return out

    def rank(self, scores: dict, free: Optional[torch.Tensor] = None) -> torch.Tensor:
        """(B,) the start kept per context from the starts' scores (each (B, N)) and the verdict, by ``select``."""
        return pick_start(scores["energy"], free, [scores[n] for n in self.select])

    def pick(self, state, rep, energy) -> torch.Tensor:
        """(B,) the start ``select`` keeps per context, from N settled states per context (B x N, D) and their
        final energies (B x N,); no verdict (the steps sweep's reading of one run)."""
        B = len(energy) // self.per_round
        return self.rank({k: v.reshape(B, -1) for k, v in self.scores(state, rep, energy).items()})

    def __call__(self, context, generator: Optional[torch.Generator] = None) -> MethodOutput:
        B, N = len(context), self.per_round
        rounds = 1 if self.settling.record else self.rounds
        first = self.settle_round(context, generator)
        if rounds == 1:
            parts, ran = [first], torch.ones(B, N, dtype=torch.bool, device=first["energy"].device)
            keys = ("energy", "free", "state", "start", "paths", "diverged", *SCORES[1:])
            whole = {k: first[k] for k in keys if k in first}
        else:
            parts, whole, ran = self.more_rounds(context, generator, first, rounds)
        scores = {n: whole[n] for n in SCORES if n in whole}
        pick = self.rank(scores, whole["free"])
        rows = torch.arange(B, device=pick.device)
        settled = first["out"].info if rounds == 1 else {"state": whole["state"].flatten(0, 1)}
        stats = SettleStats.cat([p["out"].info["stats"] for p in parts])
        info = {"state": whole["state"][rows, pick], "start": whole["start"][rows, pick], "energy": whole["energy"],
                "picked": pick, "verdict": whole["free"], "all_paths": whole["paths"], "all_starts": whole["start"],
                "all_diverged": whole["diverged"], "ran": ran, "scores": scores, "context": context, "settled": settled,
                "stats": stats}
        learned = 1.0 if is_learned(self.settling.constraint) else 0.0
        settled_starts = [len(p["rep"]) for p in parts]
        net = sum(m * (p["out"].net_evals + learned) for m, p in zip(settled_starts, parts)) / B
        grad = sum(m * p["out"].grad_evals for m, p in zip(settled_starts, parts)) / B
        return MethodOutput(whole["paths"][rows, pick], whole["diverged"][rows, pick], net_evals=net,
                            grad_evals=grad, info=info)

    def more_rounds(self, context, generator, first: dict, rounds: int):
        """Rounds 2.. for the contexts whose verdict grades none of their starts 0 so far: the per-round
        parts, the (B, starts x rounds) tensors (NaN states, inf energy and diverged where not settled), ``ran``."""
        B, N = len(context), self.per_round
        fill = {"energy": float("inf"), "free": float("inf"), "diverged": True, "state": float("nan"),
                "start": float("nan"), "paths": float("nan"), **{n: float("inf") for n in SCORES[1:] if n in first}}
        whole = {k: torch.full((B, N * rounds, *first[k].shape[2:]), v, dtype=first[k].dtype,
                               device=first[k].device) for k, v in fill.items()}
        ran = torch.zeros(B, N * rounds, dtype=torch.bool, device=first["energy"].device)
        todo, part, parts = torch.arange(B, device=ran.device), first, [first]
        for r in range(rounds):
            if r > 0:
                part = self.settle_round(context[todo], generator, first=r * self.starts)
                parts.append(part)
            cols = slice(r * N, (r + 1) * N)
            for k in fill:
                whole[k][todo, cols] = part[k]
            ran[todo, cols] = True
            todo = todo[~((part["free"] == 0) & torch.isfinite(part["energy"])).any(1)]
            if len(todo) == 0:
                break
        return parts, whole, ran

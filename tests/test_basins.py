"""Settling to convergence and the measurements of learned basins, against closed forms:

- the operator's stopping rule on a quadratic: gradient descent on E = a/2 |x|^2 shrinks |g| by (1 - lr a)
  per step, so each path stops at the first round boundary where a |x0| (1 - lr a)^k < tol, with exactly
  the state of a plain k-step run;
- the denoising score-matching term of a critic equals its definition for an energy with a known gradient;
- Lemma 2 on a quadratic: L = a, so eta L = lr a; below 2 every step decreases by the promised amount,
  above 2 the energy grows and the run is not stable;
- validity read off one long run equals the validity of separate runs of each length;
- the recorder's descent check reads the state the operator actually moved to, so a broken operator fails it.
"""
import math

import torch

from settling.alignment import AlignmentRecorder, alignment_report
from settling.alignment.terms import descent_lemma
from settling.energies.base import Energy
from settling.experiments.phases import success_along_run
from settling.methods.multistart import MultiStartSettling
from settling.methods.settling import Settling
from settling.models.critic import MarginCritic
from settling.operator import OperatorConfig, settle
from settling.states import Euclidean
from settling.tasks.geometric.task import GeometricTask


class Quadratic(Energy):
    def __init__(self, a: float):
        super().__init__()
        self.a = a

    def forward(self, state, context):
        return 0.5 * self.a * state.pow(2).sum(1)


class Ctx:
    """A minimal context: B rows, sliceable."""

    def __init__(self, n):
        self.seeds = torch.arange(n)

    def __len__(self):
        return len(self.seeds)

    def __getitem__(self, idx):
        out = Ctx(0)
        out.seeds = self.seeds[idx]
        return out


def test_stopping_rule_stops_each_path_at_the_closed_form_round():
    a, lr, tol, every = 2.0, 0.1, 1e-3, 5
    x0 = torch.tensor([[1.0, 0.0], [0.01, 0.0], [5.0, 5.0]], dtype=torch.float64)
    s, st = settle(x0, Ctx(3), Quadratic(a), steps=200, lr=lr, stop_tol=tol, check_every=every)
    for b in range(3):
        g0 = a * float(x0[b].norm())
        k = next(n for n in range(0, 201, every) if n and g0 * (1 - lr * a) ** n < tol)
        assert int(st.steps_used[b]) == k and bool(st.stopped[b])
        plain, _ = settle(x0[b:b + 1], Ctx(1), Quadratic(a), steps=k, lr=lr)
        assert torch.equal(s[b], plain[0])
        assert torch.all(st.energy[b, k:] == st.energy[b, k])          # held at its last value after stopping
    capped, st = settle(x0, Ctx(3), Quadratic(a), steps=10, lr=lr, stop_tol=1e-12, check_every=every)
    assert st.steps_used.tolist() == [10, 10, 10] and not st.stopped.any()


def test_denoising_score_term_matches_its_definition():
    class Known(MarginCritic):
        def __init__(self):
            super().__init__()
            self._loss_settings(Euclidean(3), 1.0, 0.0, 0.0, 1.0, (0.1, 0.3))
            self.c = torch.nn.Parameter(torch.tensor([0.5, -1.0, 2.0]))

        def forward(self, state, context):
            return 0.5 * (state - self.c).pow(2).sum(1)                 # grad E = s - c

    m = Known()
    p = torch.randn(4, 3, generator=torch.Generator().manual_seed(1))
    value = m.denoising_score(p, None, torch.Generator().manual_seed(7))
    gen = torch.Generator().manual_seed(7)
    sig = torch.tensor([0.1, 0.3, 0.1, 0.3])[:, None]
    eps = torch.randn(p.shape, generator=gen) * sig
    expected = (sig * (p + eps - m.c) - eps / sig).pow(2).sum(1).mean()
    assert torch.allclose(value, expected)


def test_descent_lemma_on_a_quadratic_is_exact():
    a = 4.0
    x0 = torch.randn(6, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    free = torch.ones(3)
    for lr, stable in ((0.3, True), (0.6, False)):                       # lr a = 1.2 < 2; 2.4 > 2
        traj = [x0]
        for _ in range(5):
            traj.append(traj[-1] - lr * a * traj[-1])
        rep = descent_lemma(Quadratic(a), torch.stack(traj), Ctx(6), free=free)
        assert math.isclose(rep["eta_L"]["max"], lr * a, rel_tol=1e-9) and rep["stable"] is stable
        if stable:
            assert rep["conditions_held"] == rep["guaranteed_decrease_when_held"] == 30
        else:
            assert rep["conditions_held"] == 0 and rep["decreased"] == 0.0
    # the clip's share: the states whose gradient norm a |x| exceeds the clip, counted independently
    traj = torch.stack([x0 * 0.5 ** t for t in range(6)])
    clip = 2.0
    expected = float((a * torch.linalg.vector_norm(traj[:-1], dim=-1) > clip).double().mean())
    assert 0 < expected < 1
    assert descent_lemma(Quadratic(a), traj, Ctx(6), free=free, clip=clip)["clip_active"] == expected
    assert descent_lemma(Quadratic(a), traj, Ctx(6), free=free)["clip_active"] is None


def test_validity_along_one_run_equals_separate_runs():
    task = GeometricTask()
    ctx = task.contexts(range(30), jitter=0.08)
    op = OperatorConfig(steps=40, stop_tol=1e-3, check_every=10)
    single = Settling(task.space, task.mean_proposal(), task.analytic_energy(), op)
    rows = success_along_run(task, single, ctx, None, [5, 20, 40])
    for r in rows[:-1]:
        sep = task.score(single.variant(steps=r["steps"], stop_tol=None)(ctx), ctx)["valid"]
        assert r["success"] == float(sep.double().mean())
    assert rows[-1]["steps"] == "converged" and rows[-1]["steps_used"]["max"] <= 40


def test_recorder_decrease_check_catches_a_broken_operator():
    task = GeometricTask()
    ctx = task.contexts(range(8), jitter=0.08)
    energy = task.analytic_energy()
    free = task.space.interior().double()
    s0 = task.mean_proposal()(ctx) + 0.3 * torch.randn(8, task.space.dim, generator=torch.Generator().manual_seed(0),
                                                     dtype=torch.float64) * free
    reports = []
    for broken in (False, True):
        rec = AlignmentRecorder(energy, energy, free, 1e-3, pointwise=False)
        kick = (lambda s: s + 0.05 * free) if broken else None      # moves the state off the step it reports
        s, _ = settle(s0, ctx, energy, steps=20, lr=1e-3, pin=task.space.pin, step_hook=rec, project=kick)
        reports.append(alignment_report(rec.finish(s, ctx))["all_steps"]["lemma"])
    ok, bad = reports
    assert ok["conditions_held"] > 0 and ok["guaranteed_decrease_when_held"] == ok["conditions_held"]
    assert bad["guaranteed_decrease_when_held"] < bad["conditions_held"]


def test_backtracking_makes_a_too_long_step_descend():
    """lr a = 3 > 2: fixed steps diverge on E = a/2 |x|^2; with backtracking each accepted step t lr satisfies
    Armijo's condition, which on this quadratic means t lr a <= 2 (1 - armijo): the energy falls every step."""
    a, lr = 3.0, 1.0
    x0 = torch.tensor([[1.0, -2.0]], dtype=torch.float64)
    _, fixed = settle(x0, Ctx(1), Quadratic(a), steps=10, lr=lr)
    assert fixed.energy[0, -1] > fixed.energy[0, 0]
    _, ls = settle(x0, Ctx(1), Quadratic(a), steps=10, lr=lr, line_search=True, armijo=1e-4)
    assert torch.all(torch.diff(ls.energy[0]) < 0) and ls.energy[0, -1] < 1e-6 * ls.energy[0, 0]


class Float32Quadratic(Quadratic):
    """a/2 |x|^2 evaluated in float32, as the learned critics are: a decrease below float32's resolution of E
    (about 6e-8 E) cannot be seen, though the gradient a x is far from 0."""

    def forward(self, state, context):
        return super().forward(state.float(), context).to(state.dtype)


def test_a_stalled_line_search_stops_the_path_only_when_asked():
    """At x = (1, 1), a = 2, lr = 1e-9: a full step lowers E = 2 by lr |g|^2 = 8e-9, under float32's spacing
    at 2 (2.4e-7), so Armijo's test fails at every halving; |g| = 2.8 never reaches stop_tol. Without
    stop_on_stall the path runs to the cap; with it, it stops at the first round boundary, marked stalled.
    On a resolvable descent (lr = 0.1) nothing stalls and the tolerance stops the path as before."""
    x0 = torch.tensor([[1.0, 1.0]], dtype=torch.float64)
    kw = dict(steps=40, lr=1e-9, stop_tol=1e-3, check_every=5, line_search=True)
    _, run_on = settle(x0, Ctx(1), Float32Quadratic(2.0), **kw)
    assert run_on.steps_used.tolist() == [40] and not run_on.stopped.any()
    _, stop = settle(x0, Ctx(1), Float32Quadratic(2.0), stop_on_stall=True, **kw)
    assert stop.steps_used.tolist() == [5] and bool(stop.stopped[0]) and bool(stop.stalled[0])
    ok_kw = {**kw, "lr": 0.1, "steps": 400}
    _, fine = settle(x0, Ctx(1), Quadratic(2.0), stop_on_stall=True, **ok_kw)
    _, before = settle(x0, Ctx(1), Quadratic(2.0), **ok_kw)
    assert bool(fine.stopped[0]) and not fine.stalled.any() and torch.equal(fine.steps_used, before.steps_used)


def test_an_option_at_its_neutral_value_leaves_the_reuse_record_alone():
    """A trained model's reuse record holds the operator's config; stop_on_stall (added later) is left out at
    False, the behaviour from before it, and is in the record when it is on."""
    from settling.operator import operator_record
    off, on = operator_record(OperatorConfig()), operator_record(OperatorConfig(stop_on_stall=True))
    assert "stop_on_stall" not in off and on["stop_on_stall"] is True
    assert {k: v for k, v in on.items() if k != "stop_on_stall"} == off


class NoisyMean:
    """A sampler for the test below: the mean proposal plus N(0, 0.5^2) on the free coordinates, from the generator."""

    def __init__(self, task):
        self.mean, self.free = task.mean_proposal(), task.space.interior().double()

    def sample(self, context, generator):
        s = self.mean(context)
        return s + 0.5 * torch.randn(s.shape, generator=generator, dtype=s.dtype) * self.free, 1


def test_every_point_of_the_steps_sweep_settles_the_same_draws():
    """A multi-start from random draws: each point of the sweep (its step counts and the configured run,
    'converged') equals a separate run from a generator of the same seed, so the sweep compares steps, not draws."""
    task = GeometricTask()
    ctx = task.contexts(range(40), jitter=0.08)
    op = OperatorConfig(steps=40, stop_tol=1e-3, check_every=10, sigma=0.0)
    multi = MultiStartSettling(task.space, NoisyMean(task), task.analytic_energy(), op, starts=2)

    def valid(method, seed):
        return task.score(method(ctx, torch.Generator().manual_seed(seed)), ctx)["valid"]

    assert not torch.equal(valid(multi, 7), valid(multi, 8))                # the draws matter on these contexts
    rows = success_along_run(task, multi, ctx, torch.Generator().manual_seed(7), [5, 40])
    for r in rows[:-1]:
        assert r["success"] == float(valid(multi.variant(steps=r["steps"], stop_tol=None), 7).double().mean())
    assert rows[-1]["success"] == float(valid(multi, 7).double().mean())

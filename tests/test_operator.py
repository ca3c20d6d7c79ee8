"""Behaviour of ``settle``: pinning, clipping, divergence flags, determinism, argument checks."""
import pytest
import torch

from settling.energies import Energy, EnergySum, ObstacleBarrier, ProposalAnchor
from settling.operator import settle
from settling.states import Pin, SplineHeights
from settling.tasks.geometric.core import make_contexts, path_metrics


class Bowl(Energy):
    def forward(self, s, context=None):
        return 0.5 * s.pow(2).sum(1)


def test_pinned_coordinates_never_move():
    pin = Pin(torch.tensor([True, False, True]), torch.tensor([1.0, 0.0, -2.0], dtype=torch.float64))
    s, stats = settle(torch.ones(4, 3, dtype=torch.float64), None, Bowl(), steps=50, lr=0.1, pin=pin, record=True)
    assert (stats.trajectory[:, :, 0] == 1.0).all() and (stats.trajectory[:, :, 2] == -2.0).all()
    assert s[:, 1].abs().max() < 1e-2


def test_clip_caps_the_applied_step_per_sample():
    s0 = torch.tensor([[100.0, 0.0], [0.1, 0.0]], dtype=torch.float64)
    s, _ = settle(s0, None, Bowl(), steps=1, lr=1.0, clip=2.0)
    torch.testing.assert_close(s, torch.tensor([[98.0, 0.0], [0.0, 0.0]], dtype=torch.float64))


def test_nan_is_flagged_per_context_and_counts_as_failure():
    class NaNForSecond(Energy):
        def forward(self, s, context=None):
            poison = torch.where(torch.arange(len(s)) == 1, float("nan"), 0.0).to(s)  # a constant: no NaN grads elsewhere
            return 0.5 * s.pow(2).sum(1) + poison

    space = SplineHeights()
    s, stats = settle(0.6 * torch.ones(3, 7, dtype=torch.float64), None, NaNForSecond(), steps=5, lr=0.1)
    assert stats.diverged.tolist() == [False, True, False]
    ctx = make_contexts(range(3), 0.08)
    m = path_metrics(space.decode(s), ctx, stats.diverged)
    assert not bool(m["success"][1])


def test_recording_is_off_by_default_and_results_are_identical_with_it_on():
    ctx = make_contexts(range(8), 0.08)
    space = SplineHeights()
    h0 = 0.1 * torch.randn(8, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
    energy = EnergySum([ObstacleBarrier(space), ProposalAnchor()])
    ctx = ctx.with_anchor(h0)
    a, sa = settle(h0, ctx, energy, steps=30, lr=0.025, clip=2.0)
    b, sb = settle(h0, ctx, energy, steps=30, lr=0.025, clip=2.0, record=True)
    assert sa.trajectory is None and sb.trajectory.shape == (31, 8, 7)
    assert torch.equal(a, b) and torch.equal(sa.energy, sb.energy)
    torch.testing.assert_close(sb.trajectory[-1], b)


@pytest.mark.parametrize("kwargs, key", [({"steps": -1, "lr": 0.1}, "steps"), ({"steps": 3, "lr": -0.1}, "lr"),
                                         ({"steps": 3, "lr": 0.1, "clip": 0.0}, "clip")])
def test_bad_arguments_name_the_problem(kwargs, key):
    with pytest.raises(ValueError, match=key):
        settle(torch.zeros(2, 3), None, Bowl(), **kwargs)


def test_tie_break_shape_is_checked():
    with pytest.raises(ValueError, match="tie_break"):
        settle(torch.zeros(2, 3), None, Bowl(), steps=1, lr=0.1, tie_break=torch.zeros(3))


def test_projection_is_applied_after_every_step():
    """Proj onto a box: the iterates never leave it, and the bowl's minimum inside it is reached."""
    lo, hi = 0.5, 2.0
    s, stats = settle(torch.full((3, 4), 1.5, dtype=torch.float64), None, Bowl(), steps=40, lr=0.2,
                      project=lambda z: z.clamp(lo, hi), record=True)
    assert (stats.trajectory[1:] >= lo).all() and (stats.trajectory[1:] <= hi).all()
    torch.testing.assert_close(s, torch.full((3, 4), lo, dtype=torch.float64))


def test_chunked_and_whole_batch_agree_to_rounding():
    ctx = make_contexts(range(50), 0.08)
    space = SplineHeights()
    h0 = 0.2 * torch.randn(50, 7, dtype=torch.float64, generator=torch.Generator().manual_seed(1))
    ctx = ctx.with_anchor(h0)
    energy = EnergySum([ObstacleBarrier(space), ProposalAnchor()])
    a, sa = settle(h0, ctx, energy, steps=20, lr=0.025, clip=2.0, chunk=None)
    b, sb = settle(h0, ctx, energy, steps=20, lr=0.025, clip=2.0, chunk=7)
    # A 1-row chunk (50 = 7 * 7 + 1) makes BLAS use another kernel: equal to rounding, not bitwise.
    torch.testing.assert_close(a, b, rtol=0, atol=1e-13)
    torch.testing.assert_close(sa.energy, sb.energy, rtol=1e-12, atol=1e-12)
    assert torch.equal(sa.diverged, sb.diverged)
    c, _ = settle(h0, ctx, energy, steps=20, lr=0.025, clip=2.0, chunk=7)
    assert torch.equal(b, c)  # the same call twice: bit-identical

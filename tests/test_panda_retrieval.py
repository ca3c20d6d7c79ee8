"""The nearest training demonstrations as a sampler: a neighbour's bend laid on the problem's own line, the
neighbours in the problem's family, nearest first."""
from dataclasses import dataclass

import pytest
import torch

from settling.errors import ConfigError
from settling.tasks.panda.retrieval import NearestDemonstrations, deviations, nearest

W = 6


def line(start, goal):
    return start[:, None] + torch.linspace(0, 1, W, dtype=torch.float64)[None, :, None] * (goal - start)[:, None]


@dataclass
class Problems:                       # what the sampler reads of a PandaContext
    start: torch.Tensor
    goal: torch.Tensor
    family: torch.Tensor

    def __len__(self):
        return len(self.start)


def test_a_paths_deviation_is_its_bend_off_its_own_straight_line():
    g = torch.Generator().manual_seed(0)
    start, goal = (torch.randn(2, 7, dtype=torch.float64, generator=g) for _ in range(2))
    bend = torch.zeros(2, W, 7, dtype=torch.float64)
    bend[:, 1:-1] = torch.randn(2, W - 2, 7, dtype=torch.float64, generator=g)
    torch.testing.assert_close(deviations(line(start, goal) + bend), bend, atol=1e-12, rtol=0)


def test_the_neighbours_are_in_the_problems_family_nearest_first():
    bank = torch.tensor([[0.0] * 14, [1.0] * 14, [0.1] * 14, [5.0] * 14, [0.5] * 14], dtype=torch.float64)
    family = torch.tensor([0, 0, 1, 0, 0])
    near = nearest(torch.full((1, 14), 0.2, dtype=torch.float64), torch.tensor([0]), bank, family, 3)
    assert near.tolist() == [[0, 4, 1]]                     # row 2 is nearer than all but in another family
    with pytest.raises(ConfigError, match="fewer than 2"):
        nearest(torch.zeros(1, 14, dtype=torch.float64), torch.tensor([1]), bank, family, 2)


def test_the_sampler_draws_the_index_th_neighbours_bend_as_the_state():
    g = torch.Generator().manual_seed(1)
    ends = torch.randn(3, 2, 7, dtype=torch.float64, generator=g)
    bends = torch.zeros(3, W, 7, dtype=torch.float64)
    bends[:, 1:-1] = torch.randn(3, W - 2, 7, dtype=torch.float64, generator=g)
    paths = line(ends[:, 0], ends[:, 1]) + bends
    calls = []

    def bank():
        calls.append(1)
        return paths, torch.tensor([0, 0, 0])

    sampler = NearestDemonstrations(bank)
    ctx = Problems(ends[[2, 2], 0] + 1e-3, ends[[2, 2], 1], torch.tensor([0, 0]))   # near demonstration 2
    states, evals = sampler.sample(ctx, index=torch.tensor([0, 1]))
    d = torch.cdist(torch.cat([ctx.start, ctx.goal], 1)[:1], torch.cat([ends[:, 0], ends[:, 1]], 1))[0]
    second = int(d.argsort()[1])
    assert evals == 0 and states.shape == (2, (W - 2) * 7)
    torch.testing.assert_close(states[0], bends[2, 1:-1].flatten(), atol=1e-12, rtol=0)
    torch.testing.assert_close(states[1], bends[second, 1:-1].flatten(), atol=1e-12, rtol=0)
    sampler.sample(ctx)                                      # no index: the nearest; the bank is read once
    assert calls == [1]

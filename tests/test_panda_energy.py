"""The Panda path energy against closed forms and a property the operator must give it:

- on the straight line from start to goal, the smoothness term is |goal - start|^2 exactly (W - 1 equal
  steps of (goal - start) / (W - 1), weighted by W - 1);
- the collision term is 0 exactly when every sphere clears every primitive by the margin, and the limit
  term is 0 inside the URDF's limits;
- the batched context slices like its rows, and padding primitives never touch the arm;
- settling with the line search lowers the energy at every step on the fixture problems.
"""
from pathlib import Path

import pytest
import torch

pytest.importorskip("pytorch_kinematics")
from settling.operator import settle  # noqa: E402
from settling.tasks.panda import problems as P  # noqa: E402
from settling.tasks.panda.energy import PandaProblems, PathEnergy, full_path  # noqa: E402
from settling.tasks.panda.kinematics import SphereArm  # noqa: E402

FIX = Path(__file__).parent / "fixtures" / "panda"
LOWER = [-2.9671, -1.8326, -2.9671, -3.1416, -2.9671, -0.0873, -2.9671]     # the URDF's limits
UPPER = [2.9671, 1.8326, 2.9671, 0.0, 2.9671, 3.8223, 2.9671]


def fixture(family, index):
    return P.load_problem(FIX, family, index)


@pytest.fixture(scope="module")
def setup():
    arm = SphereArm(FIX / "panda_spherized.urdf")
    ctx = PandaProblems.of([fixture("cage", 1), fixture("table_pick", 58)])
    return arm, ctx


def test_terms_against_closed_forms(setup):
    arm, ctx = setup
    W = 12
    s = ctx.straight(W)
    smooth_only = PathEnergy(arm, LOWER, UPPER, collision=0.0, limits=0.0)
    assert torch.allclose(smooth_only(s, ctx), (ctx.goal - ctx.start).pow(2).sum(1), rtol=1e-12)
    energy = PathEnergy(arm, LOWER, UPPER, smooth=0.0, limits=0.0)
    clear = energy.clearance(full_path(s, ctx), ctx)
    hit = energy(s, ctx)
    assert torch.equal(hit == 0, (clear >= energy.margin).flatten(1).all(1))
    assert (~ctx.real[0]).any() and torch.isinf(clear[0][..., ~ctx.real[0]]).all()   # row 0 is padded
    limits_only = PathEnergy(arm, LOWER, UPPER, collision=0.0, smooth=0.0)
    assert torch.all(limits_only(s, ctx) == 0)
    bent = s.clone().reshape(2, W - 2, 7)
    bent[:, :, 3] = 0.5                                                      # joint 4 above its upper limit 0
    assert torch.allclose(limits_only(bent.flatten(1), ctx), 100.0 * (W - 2) * torch.tensor([0.25, 0.25],
                          dtype=torch.float64))


def test_context_slices_like_its_rows(setup):
    _, ctx = setup
    one = ctx[1:2]
    assert one.ids == [ctx.ids[1]] and torch.equal(one.start, ctx.start[1:2]) and torch.equal(one.real, ctx.real[1:2])
    picked = ctx[torch.tensor([1, 0])]
    assert picked.ids == [ctx.ids[1], ctx.ids[0]] and torch.equal(picked.goal[0], ctx.goal[1])


def test_line_search_settling_lowers_the_energy_every_step(setup):
    arm, ctx = setup
    energy = PathEnergy(arm, LOWER, UPPER)
    _, st = settle(ctx.straight(12), ctx, energy, steps=15, lr=1e-3, line_search=True)
    assert torch.all(torch.diff(st.energy, dim=1) <= 0) and torch.all(st.energy[:, -1] < st.energy[:, 0])

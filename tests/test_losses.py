"""The critic's regularised margin loss against values worked out by hand.

Model: E(s, f) = a/2 |s|^2 + f, with one parameter a = 1, so grad_s E = a s and dE/da = |s|^2 / 2.

    pair   s+       s-       f      E(s+)              E(s-)            E+ - E- + m (m = 1)
    0      (1, 2)   (0, 0)   0.5    5/2 + 0.5 = 3.0    0 + 0.5 = 0.5    3.5
    1      (0, 1)   (2, 0)   -1     1/2 - 1 = -0.5     2 - 1 = 1.0      -0.5  -> hinge 0

    hinge mean                  (3.5 + 0) / 2                          = 1.75
    energy term, mean E+^2+E-^2 ((9 + 0.25) + (0.25 + 1)) / 2         = 5.25
    gradient term, mean |a s+|^2 (5 + 1) / 2                           = 3
    loss (energy_reg 0.1, grad_reg 0.2) = 1.75 + 0.525 + 0.6           = 2.875

dLoss/da:
    hinge: only pair 0 is active, d(E+ - E-)/da = (5 - 0)/2 = 2.5, mean  -> 2.5 / 2 = 1.25
    energy: 0.1 * mean(E+ |s+|^2 + E- |s-|^2) = 0.1 * (3*5 + 0.5*0 + (-0.5)*1 + 1*4) / 2 = 0.925
    gradient: 0.2 * mean(2 a |s+|^2) = 0.2 * (10 + 2) / 2 = 1.2      (needs create_graph)
    total 3.375
"""
import pytest
import torch

from settling.models.critic import MarginCritic, margin_loss
from settling.tasks.base import Batch


class HalfSquare(MarginCritic):
    """The model above, trained by the critics' own loss (``MarginCritic.loss``)."""

    def __init__(self, margin=1.0, energy_reg=0.1, grad_reg=0.2):
        super().__init__()
        self.a = torch.nn.Parameter(torch.tensor(1.0, dtype=torch.float64))
        # Set directly (not through the config check, which refuses margin 0): the loss is the subject here.
        self.margin, self.energy_reg, self.grad_reg = float(margin), float(energy_reg), float(grad_reg)
        self.dsm_weight, self.dsm_sigmas = 0.0, [0.05]      # the denoising score-matching term: off (not worked above)

    def forward(self, s, feats):
        return 0.5 * self.a * s.pow(2).sum(1) + feats[:, 0]


def regularised_margin_loss(model, sp, sn, feats):
    """(loss, hinge, E(s+), E(s-)) of ``model.loss`` on these pairs; the hinge is recomputed from the energies
    the loss logs, and checked against the violation rate it logs."""
    loss, logs = model.loss(Batch(feats, positives=sp, negatives=sn), torch.Generator().manual_seed(0))
    e_pos, e_neg = logs["energies/positives"], logs["energies/negatives"]
    hinge = margin_loss(e_pos, e_neg, model.margin)
    assert logs["margin_violation_rate"] == pytest.approx(float((hinge > 0).double().mean()))
    return loss, hinge, e_pos, e_neg


def _pairs():
    sp = torch.tensor([[1.0, 2.0], [0.0, 1.0]], dtype=torch.float64)
    sn = torch.tensor([[0.0, 0.0], [2.0, 0.0]], dtype=torch.float64)
    feats = torch.tensor([[0.5], [-1.0]], dtype=torch.float64)
    return sp, sn, feats


def _loss(margin=1.0, energy_reg=0.1, grad_reg=0.2):
    model = HalfSquare(margin, energy_reg, grad_reg)
    sp, sn, feats = _pairs()
    return model, regularised_margin_loss(model, sp, sn, feats)


def test_regularised_margin_loss_hand_values():
    model, (loss, hinge, e_pos, e_neg) = _loss()
    torch.testing.assert_close(e_pos, torch.tensor([3.0, -0.5], dtype=torch.float64))
    torch.testing.assert_close(e_neg, torch.tensor([0.5, 1.0], dtype=torch.float64))
    torch.testing.assert_close(hinge, torch.tensor([3.5, 0.0], dtype=torch.float64))
    assert loss.item() == pytest.approx(2.875, abs=1e-12)
    (da,) = torch.autograd.grad(loss, model.a)
    assert da.item() == pytest.approx(3.375, abs=1e-12)


@pytest.mark.parametrize("energy_reg, grad_reg, expected, expected_da", [
    (0.0, 0.0, 1.75, 1.25),                    # hinge alone
    (0.1, 0.0, 1.75 + 0.525, 1.25 + 0.925),    # + energy term
    (0.0, 0.2, 1.75 + 0.6, 1.25 + 1.2),        # + gradient penalty on the positives
])
def test_each_term_separately(energy_reg, grad_reg, expected, expected_da):
    model, (loss, *_) = _loss(energy_reg=energy_reg, grad_reg=grad_reg)
    assert loss.item() == pytest.approx(expected, abs=1e-12)
    (da,) = torch.autograd.grad(loss, model.a)
    assert da.item() == pytest.approx(expected_da, abs=1e-12)


def test_margin_moves_the_hinge():
    # m = 4: pair 0: 3.0 - 0.5 + 4 = 6.5; pair 1: -0.5 - 1.0 + 4 = 2.5; mean 4.5.
    # m = 1.5: pair 1 sits exactly on the margin, -1.5 + 1.5 = 0: no loss.
    _, (loss, hinge, *_) = _loss(margin=4.0, energy_reg=0.0, grad_reg=0.0)
    torch.testing.assert_close(hinge, torch.tensor([6.5, 2.5], dtype=torch.float64))
    assert loss.item() == pytest.approx(4.5, abs=1e-12)
    _, (_, hinge, *_) = _loss(margin=1.5, energy_reg=0.0, grad_reg=0.0)
    torch.testing.assert_close(hinge, torch.tensor([4.0, 0.0], dtype=torch.float64))


def test_gradient_penalty_reads_the_positives_only():
    """Moving the negatives changes E(s-) but not the gradient term: with the hinge inactive on
    both pairs (margin 0 and E(s-) raised), the loss is exactly 0.2 * 3 = 0.6."""
    model = HalfSquare(margin=0.0, energy_reg=0.0, grad_reg=0.2)
    sp, sn, feats = _pairs()
    sn = sn + 10.0                                       # E(s-) >= 50 > E(s+): hinge 0 everywhere
    loss, hinge, _, _ = regularised_margin_loss(model, sp, sn, feats)
    assert hinge.abs().max() == 0
    assert loss.item() == pytest.approx(0.6, abs=1e-12)

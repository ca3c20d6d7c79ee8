"""State parameterisations against independent references (scipy) and the adjoint identity."""
import numpy as np
import torch
from scipy.interpolate import CubicSpline

from settling.states import (
    PAPER_KNOTS,
    SplineHeights,
    Waypoints,
    clamped_cubic_spline_basis,
)


def test_spline_basis_equals_scipy_clamped_cubic_spline():
    rng = np.random.default_rng(0)
    x = np.linspace(-1, 1, 40)
    knots = np.array(PAPER_KNOTS)
    B = clamped_cubic_spline_basis(knots, x)
    for _ in range(20):
        h = rng.normal(size=len(knots))
        np.testing.assert_allclose(B @ h, CubicSpline(knots, h, bc_type="clamped")(x), rtol=0, atol=1e-13)


def test_spline_basis_on_other_knots_and_points():
    rng = np.random.default_rng(1)
    knots = np.sort(rng.uniform(-2, 3, 9))
    x = rng.uniform(knots[0], knots[-1], 57)
    h = rng.normal(size=9)
    np.testing.assert_allclose(clamped_cubic_spline_basis(knots, x) @ h,
                               CubicSpline(knots, h, bc_type="clamped")(x), atol=1e-12)


def test_pullback_is_the_transpose_of_decode():
    torch.manual_seed(0)
    for space in (SplineHeights(), Waypoints(40)):
        s = torch.randn(5, space.dim, dtype=torch.float64)
        w = torch.randn(5, 40, 2, dtype=torch.float64)
        y = space.decode(s)
        # <decode(s) - decode(0), w> = <s, pullback(w)> for a linear (affine in x) map.
        lhs = ((y - space.decode(torch.zeros_like(s))) * w).sum(dim=(1, 2))
        rhs = (s * space.pullback(w)).sum(1)
        torch.testing.assert_close(lhs, rhs)


def test_encode_inverts_decode():
    space = SplineHeights()
    h = torch.randn(4, space.dim, dtype=torch.float64)
    torch.testing.assert_close(space.encode(space.decode(h)), h)


def test_spline_pins_endpoints_to_start_and_goal_heights():
    pin = SplineHeights(start=(-1.0, 0.0), goal=(1.0, 0.0)).pin
    assert SplineHeights().pin is None
    assert pin.mask.tolist() == [True, False, False, False, False, False, True]
    assert pin.values[pin.mask].tolist() == [0.0, 0.0]

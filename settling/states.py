"""State parameterisations: how a flat settling state (B, D) maps to a path of waypoints.

Both parameterisations of the paper's geometric task are *linear* maps from the state to the
(N, 2) waypoint array, so each is one fixed basis and its transpose:

- ``Waypoints``: the state is the (N, 2) waypoint array itself, flattened row-major (D = 2N).
- ``SplineHeights``: the state is the heights of K control points at fixed x; the path is the
  clamped cubic spline through them (zero end slopes, as ``scipy.interpolate.CubicSpline`` with
  ``bc_type='clamped'``), sampled at the N waypoint x. The waypoint x are fixed.

- ``Euclidean``: the state is the answer itself (a fused reading, a vector of logits); nothing is
  pinned and ``decode`` is the identity.

Energies that live on waypoints use ``decode`` for the forward map and ``pullback`` (the
transposed Jacobian) to bring a waypoint gradient back to the state, so an analytic gradient
costs one small matmul per step.

A space owns its ``pin``: the coordinates the task holds fixed (a path's start and goal), or None.
``spec()`` is the plain dict a learned model is built from and a checkpoint records;
``make_state_space(**spec)`` rebuilds the same space.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional

import numpy as np
import torch
from torch import nn

# Knots of the released 7-control-point parameterisation (docs/protocol.md).
PAPER_KNOTS = (-1.0, -0.65, -0.4, 0.0, 0.4, 0.65, 1.0)


def clamped_cubic_spline_basis(knots: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(len(x), len(knots)) matrix B with spline(x) = B @ heights, zero slope at both ends.

    Solves the standard tridiagonal system for the knot slopes m_i (Hermite form):
        h_i m_{i-1} + 2 (h_{i-1} + h_i) m_i + h_{i-1} m_{i+1} = 3 (h_i d_{i-1} + h_{i-1} d_i),
    with m_0 = m_n = 0, once per unit height vector, then evaluates the cubic Hermite pieces.
    """
    knots = np.asarray(knots, dtype=np.float64)
    x = np.asarray(x, dtype=np.float64)
    n = len(knots)
    if n < 2 or np.any(np.diff(knots) <= 0):
        raise ValueError("spline knots must be strictly increasing and at least two")
    h = np.diff(knots)                                      # (n-1,)
    eye = np.eye(n)
    delta = (eye[1:] - eye[:-1]) / h[:, None]               # (n-1, n): secant slopes per unit height
    # Interior slope equations (clamped: m_0 = m_{n-1} = 0).
    A = np.zeros((n, n))
    rhs = np.zeros((n, n))
    A[0, 0] = A[-1, -1] = 1.0
    for i in range(1, n - 1):
        A[i, i - 1] = h[i]
        A[i, i] = 2.0 * (h[i - 1] + h[i])
        A[i, i + 1] = h[i - 1]
        rhs[i] = 3.0 * (h[i] * delta[i - 1] + h[i - 1] * delta[i])
    slopes = np.linalg.solve(A, rhs)                        # (n, n): slope at knot i per unit height j

    seg = np.clip(np.searchsorted(knots, x, side="right") - 1, 0, n - 2)
    t = (x - knots[seg]) / h[seg]
    h00 = 2 * t**3 - 3 * t**2 + 1
    h10 = t**3 - 2 * t**2 + t
    h01 = -2 * t**3 + 3 * t**2
    h11 = t**3 - t**2
    basis = (h00[:, None] * eye[seg] + h01[:, None] * eye[seg + 1]
             + (h10 * h[seg])[:, None] * slopes[seg] + (h11 * h[seg])[:, None] * slopes[seg + 1])
    return basis


@dataclass(frozen=True)
class Pin:
    """Coordinates held fixed by the operator: after every step, state[:, mask] := values[mask]."""

    mask: torch.Tensor    # (D,) bool
    values: torch.Tensor  # (D,)


class StateSpace(nn.Module):
    """A linear map from a flat state (B, D) to waypoints (B, N, 2), with the task's pinned coordinates.

    The operator's hot path uses the column form: ``decode_xy`` gives x and y, each (B, N) or
    broadcastable to it, and ``pullback_xy`` takes their gradients. When ``fixed_x`` is True the
    x column does not depend on the state and energies may skip its gradient (pass None).
    """

    dim: int
    n_waypoints: int
    fixed_x: bool = False
    pin: Optional[Pin] = None

    def interior(self) -> torch.Tensor:
        """(D,) bool: the coordinates the operator may move (all of them when nothing is pinned)."""
        return torch.ones(self.dim, dtype=torch.bool) if self.pin is None else ~self.pin.mask

    def spec(self) -> dict:
        raise NotImplementedError

    def decode_xy(self, state: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        raise NotImplementedError

    def pullback_xy(self, grad_x, grad_y: torch.Tensor) -> torch.Tensor:
        """Transposed Jacobian of ``decode_xy``: (B, N) gradients of x and y -> (B, D)."""
        raise NotImplementedError

    def decode(self, state: torch.Tensor) -> torch.Tensor:
        x, y = self.decode_xy(state)
        return torch.stack((x.expand_as(y), y), dim=-1)                        # (B, N, 2)

    def pullback(self, grad_waypoints: torch.Tensor) -> torch.Tensor:
        """Transposed Jacobian of ``decode``: (B, N, 2) waypoint gradient -> (B, D)."""
        return self.pullback_xy(grad_waypoints[..., 0], grad_waypoints[..., 1])

    def encode(self, waypoints: torch.Tensor) -> torch.Tensor:
        """The state whose decoded path is closest (least squares) to ``waypoints``."""
        raise NotImplementedError



class Waypoints(StateSpace):
    """State = the waypoint array itself, (N, 2) flattened row-major: D = 2N. With ``start`` and
    ``goal`` the first and last waypoints are pinned to them."""

    def __init__(self, n_waypoints: int = 40, start=None, goal=None):
        super().__init__()
        self.n_waypoints = n_waypoints
        self.dim = 2 * n_waypoints
        self.ends = None if start is None else (tuple(map(float, start)), tuple(map(float, goal)))
        if self.ends is not None:
            mask = torch.zeros(n_waypoints, 2, dtype=torch.bool)
            mask[0] = mask[-1] = True
            values = torch.zeros(n_waypoints, 2, dtype=torch.float64)
            values[0] = torch.as_tensor(self.ends[0], dtype=torch.float64)
            values[-1] = torch.as_tensor(self.ends[1], dtype=torch.float64)
            self.pin = Pin(mask.reshape(-1), values.reshape(-1))

    def spec(self) -> dict:
        ends = {} if self.ends is None else {"start": list(self.ends[0]), "goal": list(self.ends[1])}
        return {"kind": "waypoints", "n_waypoints": self.n_waypoints, **ends}

    def decode_xy(self, state):
        wp = state.reshape(state.shape[0], self.n_waypoints, 2)
        return wp[..., 0], wp[..., 1]

    def decode(self, state):
        return state.reshape(state.shape[0], self.n_waypoints, 2)

    def pullback_xy(self, grad_x, grad_y):
        return torch.stack((grad_x, grad_y), dim=-1).reshape(grad_y.shape[0], self.dim)

    def pullback(self, grad_waypoints):
        return grad_waypoints.reshape(grad_waypoints.shape[0], self.dim)

    def encode(self, waypoints):
        return waypoints.reshape(waypoints.shape[0], self.dim)


class SplineHeights(StateSpace):
    """State = control-point heights; path y = basis @ heights at fixed x (clamped cubic spline).
    With ``start`` and ``goal`` the first and last heights are pinned to their y."""

    fixed_x = True

    def __init__(self, knots=PAPER_KNOTS, n_waypoints: int = 40, x_range=(-1.0, 1.0), start=None, goal=None):
        super().__init__()
        self.knots = tuple(float(k) for k in knots)
        self.n_waypoints = n_waypoints
        self.x_range = (float(x_range[0]), float(x_range[1]))
        self.dim = len(self.knots)
        self.ends = None if start is None else (tuple(map(float, start)), tuple(map(float, goal)))
        if self.ends is not None:
            mask = torch.zeros(self.dim, dtype=torch.bool)
            mask[0] = mask[-1] = True
            values = torch.zeros(self.dim, dtype=torch.float64)
            values[0], values[-1] = self.ends[0][1], self.ends[1][1]
            self.pin = Pin(mask, values)
        x = np.linspace(x_range[0], x_range[1], n_waypoints)
        self.register_buffer("x", torch.from_numpy(x), persistent=False)     # (N,)
        basis = clamped_cubic_spline_basis(np.array(self.knots), x)
        self.register_buffer("basis", torch.from_numpy(basis), persistent=False)    # (N, K)
        # Least-squares encoding as one fixed matrix: a LAPACK solve per call is not bit-reproducible.
        self.register_buffer("basis_pinv", torch.from_numpy(np.linalg.pinv(basis)), persistent=False)  # (K, N)

    # The basis follows the state's dtype (a no-op when they agree), so one space serves float64 and float32.
    def decode_xy(self, state):
        return self.x.to(state.dtype), state @ self.basis.to(state.dtype).T    # (N,), (B, N)

    def pullback_xy(self, grad_x, grad_y):
        return grad_y @ self.basis.to(grad_y.dtype)                             # (B, K): x is fixed

    def encode(self, waypoints):
        return waypoints[..., 1] @ self.basis_pinv.to(waypoints.dtype).T        # (B, N) @ (N, K)

    def spec(self) -> dict:
        ends = {} if self.ends is None else {"start": list(self.ends[0]), "goal": list(self.ends[1])}
        return {"kind": "spline", "knots": list(self.knots), "n_waypoints": self.n_waypoints,
                "x_range": list(self.x_range), **ends}


class Euclidean(StateSpace):
    """State = the answer itself, (B, D): nothing pinned, ``decode`` is the identity (no path)."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = self.n_waypoints = int(dim)

    def decode(self, state):
        return state

    def encode(self, answer):
        return answer

    def spec(self) -> dict:
        return {"kind": "euclidean", "dim": self.dim}


def uniform_knots(n_knots: int, x_range=(-1.0, 1.0)) -> tuple:
    return tuple(float(k) for k in np.linspace(x_range[0], x_range[1], n_knots))


STATE_KINDS = ("spline", "waypoints")


def make_state_space(kind: str, n_waypoints: int = 40, n_knots: int | None = None, *, knots=None,
                     x_range=(-1.0, 1.0), start=None, goal=None, dim: int | None = None) -> StateSpace:
    """'spline': the paper's 7 knots, ``knots`` given, or ``n_knots`` uniform knots; 'waypoints': the (N, 2)
    array; 'euclidean': a plain ``dim``-vector. ``start`` and ``goal`` pin a path's ends."""
    if kind == "spline":
        if n_knots is not None and n_knots < 3:
            raise ValueError(f"a spline state needs at least 3 knots, got {n_knots}")
        if knots is None:
            knots = PAPER_KNOTS if n_knots is None else uniform_knots(n_knots, x_range)
        return SplineHeights(knots=knots, n_waypoints=n_waypoints, x_range=x_range, start=start, goal=goal)
    if kind == "waypoints":
        return Waypoints(n_waypoints, start=start, goal=goal)
    if kind == "euclidean":
        return Euclidean(dim)
    raise ValueError(f"unknown state parameterisation {kind!r}; expected 'spline' or 'waypoints'")

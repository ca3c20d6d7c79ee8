"""Joint-space paths whose ends are the context's start and goal: what the Panda and the planar arm share.

A path has W waypoints q_0 .. q_{W-1} of J joints, q_0 the start and q_{W-1} the goal. Its state is the W - 2 free
waypoints less the straight joint-space line's, flattened to (B, (W - 2) J): the straight line is the state 0, and
the pinned ends are not in the state at all, so every model reads a vector of one size whatever the context.
"""
from __future__ import annotations

import torch


class JointPathContext:
    """What a context with ``start``, ``goal`` (B, J) and ``waypoints`` (W) gives its paths (mixed into a
    ``BatchedContext`` dataclass)."""

    def straight(self) -> torch.Tensor:
        """(B, W, J): the straight joint-space line from start to goal."""
        return straight_line(self.start, self.goal, self.waypoints)

    def path(self, state: torch.Tensor) -> torch.Tensor:
        """(B, W, J): the path of ``state`` (B, (W - 2) J), its deviation from the straight line."""
        return joint_path(state.to(self.start.dtype), self.start, self.goal, self.waypoints)

    def state_of(self, path: torch.Tensor) -> torch.Tensor:
        """The state (B, (W - 2) J) of a path (B, W, J) with these ends."""
        return joint_state(path, self.start, self.goal)


def straight_line(start: torch.Tensor, goal: torch.Tensor, waypoints: int) -> torch.Tensor:
    """(B, W, J): the straight joint-space line from ``start`` to ``goal`` (B, J)."""
    t = torch.linspace(0, 1, waypoints, dtype=start.dtype, device=start.device)[:, None]
    return start[:, None] + t * (goal - start)[:, None]


def joint_path(state: torch.Tensor, start: torch.Tensor, goal: torch.Tensor, waypoints: int) -> torch.Tensor:
    """(B, W, J): the path of ``state`` (B, (W - 2) J), its deviation from the straight line (in ``state``'s dtype)."""
    line = straight_line(start, goal, waypoints)
    free = line[:, 1:-1] + state.reshape(state.shape[0], waypoints - 2, start.shape[-1])
    return torch.cat((line[:, :1], free, line[:, -1:]), 1)


def joint_state(path: torch.Tensor, start: torch.Tensor, goal: torch.Tensor) -> torch.Tensor:
    """The state (B, (W - 2) J) of a path (B, W, J) with these ends."""
    return (path[:, 1:-1] - straight_line(start, goal, path.shape[1])[:, 1:-1]).flatten(1)


class StraightLine(torch.nn.Module):
    """The proposal of the straight joint-space line from start to goal: the state 0 (no network)."""

    def __init__(self, dim: int):
        super().__init__()
        self.dim = dim

    def forward(self, context) -> torch.Tensor:
        return torch.zeros(len(context), self.dim, dtype=context.dtype, device=context.device)

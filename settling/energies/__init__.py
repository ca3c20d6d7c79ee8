"""Energies: ``nn.Module``s with one signature, ``energy(state (B, D), context) -> (B,)``."""
from settling.energies.analytic import (Endpoint, Energy, EnergySum, ObstacleBarrier, ProposalAnchor,
                                        ReleasedSmoothness, Smoothness, Tension, WaypointEnergy)

__all__ = ["Energy", "WaypointEnergy", "ObstacleBarrier", "ProposalAnchor", "Smoothness",
           "ReleasedSmoothness", "Endpoint", "EnergySum", "Tension"]

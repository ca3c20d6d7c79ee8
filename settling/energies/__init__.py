"""Energies: ``nn.Module``s with one signature, ``energy(state (B, D), context) -> (B,)``."""
from settling.energies.analytic import (
                                        Endpoint,
                                        ObstacleBarrier,
                                        ReleasedSmoothness,
                                        Smoothness,
                                        Tension,
                                        WaypointEnergy,
)
from settling.energies.base import Energy, EnergySum, ProposalAnchor, energy_and_grad

__all__ = ["Energy", "WaypointEnergy", "ObstacleBarrier", "ProposalAnchor", "Smoothness",
           "ReleasedSmoothness", "Endpoint", "EnergySum", "Tension", "energy_and_grad"]

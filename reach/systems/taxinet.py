"""AATS / TaxiNet: an aircraft taxiing on a runway, steered by an image-based network.

States (degrees throughout, as in the paper): p = crosstrack error [m], θ = heading error [deg].
Plant, v = L = 5:
    ṗ = v · sin(θ · π/180)
    θ̇ = (180/π) · (v/L) · tan(φ · π/180)
Network input [z1, z2, p / 6.36615, θ / 17.247995], z ∈ [-0.8, 0.8]²; output φ = steering [deg].
Grid: p ∈ [-10, 10], θ ∈ [-30, 30], 128 × 128 cells; one graph step = 1 s.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from reach.systems.closed_loop import ClosedLoopSystem, NetworkContract, StateVar

__all__ = ["TaxiNetPlant", "taxinet", "P_SCALE", "THETA_SCALE"]

P_SCALE = 6.36615
THETA_SCALE = 17.247995
DEG = np.pi / 180.0


@dataclass(frozen=True)
class TaxiNetPlant:
    """Kinematic taxiing model with speed ``v`` [m/s] and wheelbase ``wheelbase`` [m]."""

    v: float = 5.0
    wheelbase: float = 5.0

    @property
    def turn_gain(self) -> float:
        """(180/π)·(v/L): θ̇ per unit tan φ, in deg/s."""
        return (180.0 / np.pi) * self.v / self.wheelbase

    def f(self, x: np.ndarray, phi: np.ndarray) -> np.ndarray:
        """[ṗ, θ̇] for x = [p, θ] (N, 2) and φ (N,) in degrees."""
        x = np.asarray(x, dtype=float)
        dp = self.v * np.sin(x[:, 1] * DEG)
        dtheta = self.turn_gain * np.tan(np.asarray(phi, dtype=float) * DEG)
        return np.stack([dp, dtheta], axis=1)


def taxinet(cells: tuple[int, int] = (128, 128), v: float = 5.0, wheelbase: float = 5.0
            ) -> ClosedLoopSystem:
    """The paper's TaxiNet closed loop on a ``cells`` grid (default 128 × 128)."""
    return ClosedLoopSystem(
        name="taxinet",
        states=(StateVar("p", "m", -10.0, 10.0, cells[0]),
                StateVar("theta", "deg", -30.0, 30.0, cells[1])),
        contract=NetworkContract(latent_low=(-0.8, -0.8), latent_high=(0.8, 0.8),
                                 state_scale=(P_SCALE, THETA_SCALE),
                                 output_name="phi", output_unit="deg"),
        plant=TaxiNetPlant(v=v, wheelbase=wheelbase),
    )

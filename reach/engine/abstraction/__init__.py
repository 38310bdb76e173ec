"""The abstraction of a cell's controller: simulate, fit φ ≈ a·s + b, the sampled U.

    samples        the start states of a cell box (corners, then uniform)
    simulate       trajectories of the loop from a cell's start states (the ONNX network in it)
    network_eval   the network batched over many cells' states
    linearize      γ, the least-squares fit and the residual range U
    abstract_sim   the abstract loop (linear model + u) simulated, for γ growth
"""
from __future__ import annotations

__all__ = ["abstract_sim", "linearize", "network_eval", "samples", "simulate"]

"""The per-cell engine: pure functions of a system, a network and options (no store, no
argparse, no files).

    abstraction/   simulate a cell, fit φ ≈ a·s + b, the sampled U (γ, the paper's steps)
    reach_step/    sound continuous-time reachability of the abstract loop, successors, and
                   the fixed-frequency baseline's held-control step
    bounds/        sound control bounds per cell (input branch and bound, CROWN lines)
    proofs/        U proven from bounds or the checker, the verified and sharpened steps
    cell_step      one cell end to end: abstraction, reach step, successors
"""
from __future__ import annotations

__all__ = ["abstraction", "bounds", "cell_step", "proofs", "reach_step"]

"""Proofs of a cell's U and reach step (what turns a sampled cell into a certified one).

    bounded_u        U proven over γ from stored sound control bounds (interval arithmetic)
    bounded_u_step   that U's reach step, γ grown towards the escape
    verified_step    U proven by the checker's re-bloat, the verified reach step
    sharpen_step     more proofs of one cell from the same bounds (sub-boxes, minimax model)
    sampled_data     a certified cell at every sampling period ≤ H and delay ≤ D (the hold term)
"""
from __future__ import annotations

__all__ = ["bounded_u", "bounded_u_step", "sampled_data", "sharpen_step", "verified_step"]

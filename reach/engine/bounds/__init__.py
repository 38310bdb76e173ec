"""Sound control bounds per cell: [φ_min, φ_max] over cell × latents.

    block_bab        input branch and bound over blocks of cells sharing one tree
    cell_lines       the leaves' linear CROWN bounds kept per cell
    control_bounds   the options and the per-cell entry point (sound or sampled)
"""
from __future__ import annotations

__all__ = ["block_bab", "cell_lines", "control_bounds"]

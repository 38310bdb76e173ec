"""The cell graph and what is asked of it.

    cell_graph      edges from successors, P1 (safe region) and P2 (forward reach)
    p1_gap          the cells that cost the certified P1 (the gap's roots), proofs combined
    time_property   time-window properties checked on per-step time boxes
    falsify         a time-window property falsified by simulation (the network in the loop)
    stored_graphs   the sampled and the verified graph of a run's stored cell models
"""
from __future__ import annotations

__all__ = ["cell_graph", "falsify", "p1_gap", "stored_graphs", "time_property"]

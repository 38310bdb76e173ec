"""Sound one-step reachability of the abstract loop s' = f(s, a·s + b + u), u ∈ U.

    taylor_coefficients, abstraction_error the Taylor weights and the remainder of the linearization
    conservative_linearization[_batch]     one cell's / many cells' zonotope step (Taylor enclosures
                                           of its linear part included)
    reachability                           the dispatcher over both (``reach_step``)
    successors                             the grid cells a reach set meets
    fixed_frequency                        the baseline: the control held over one period
"""
from __future__ import annotations

__all__ = ["abstraction_error", "conservative_linearization", "conservative_linearization_batch",
           "fixed_frequency", "reachability", "successors", "taylor_coefficients"]

"""The P1 gap's roots and the choice between two proofs, on hand-made graphs.

Cells 0..7. Sampled graph: 0 -> 1 -> 2 -> 2, 3 -> 2, 4 -> 4, 5 -> 6 (6 unsafe), 7 -> 7.
So the sampled P1 holds 0, 1, 2, 3, 4, 7.
"""
from __future__ import annotations

import numpy as np

from reach.graph.cell_graph import CellGraph, safe_region
from reach.graph.p1_gap import better_proof, intersect_proofs, p1_gap, proof_is_usable
from reach.base.cells import cell_name

N = 8
SAMPLED = CellGraph(N, {0: [1], 1: [2], 2: [2], 3: [2], 4: [4], 5: [6], 7: [7]},
                    frozenset({6}))


def test_roots_are_where_the_loss_starts_ordered_by_their_cone():
    # certified: 2's proven step also reaches 5 (unsafe downstream, not a sampled successor),
    # 4 has no proof, 0/1/3 reach 2 along the same edges as sampled, 7 stays safe
    certified = CellGraph(N, {0: [1], 1: [2], 2: [2, 5], 3: [2], 5: [6], 7: [7]},
                          frozenset({4, 6}))
    gap = p1_gap(SAMPLED, certified)
    assert gap.candidates == frozenset({0, 1, 2, 3, 4})
    # 2's cone: 0, 1, 3 and itself = 4; 4's cone: itself = 1
    assert gap.roots == [2, 4]
    assert gap.sampled_safe == 6 and gap.certified_safe == 1


def test_a_successor_among_the_sampled_ones_is_not_a_root_and_ties_go_by_id():
    # 1's proven step reaches 2 as the sampled one does: 1 is not a root, 2 is (no proof)
    certified = CellGraph(N, {0: [1], 1: [2], 3: [3], 4: [4], 5: [6], 7: [7]},
                          frozenset({2, 3, 4, 6}))
    gap = p1_gap(SAMPLED, certified)
    assert 1 in gap.candidates and 1 not in gap.roots
    # cones: 2 <- 1 <- 0 (3 cells), 3 and 4 alone: tie between 3 and 4 by id
    assert gap.roots == [2, 3, 4]


def test_no_gap_no_roots():
    gap = p1_gap(SAMPLED, SAMPLED)
    assert gap.candidates == frozenset() and gap.roots == []


def _proof(status: str, succ: list[int], leaves: bool = False) -> dict:
    return {"verified_status": status, "verified_successors": [cell_name(s) for s in succ],
            "verified_leaves_grid": leaves}


def test_better_proof_prefers_usable_then_fewer_unsafe_then_fewer_successors():
    safe = safe_region(SAMPLED).safe_mask          # 5 and 6 unsafe
    assert not proof_is_usable(_proof("verified", [1], leaves=True))
    assert better_proof(_proof("undecided", []), _proof("verified", [5, 1]), safe)
    assert not better_proof(_proof("verified", [5, 1]), _proof("undecided", []), safe)
    assert better_proof(_proof("verified", [1, 5]), _proof("verified", [1, 2, 3]), safe)
    assert better_proof(_proof("verified", [1, 2]), _proof("verified", [1]), safe)
    # a tie keeps the current proof
    assert not better_proof(_proof("verified", [1, 2]), _proof("verified", [2, 3]), safe)
    assert not better_proof(_proof("verified", [1]), _proof("verified", [1], leaves=True),
                            np.ones(N, dtype=bool))


def test_two_usable_proofs_give_exactly_the_intersection_of_their_successors():
    """Random successor lists: the combination holds exactly the cells both list (a union with
    the other list, or a dropped shared cell, fails), keeps the better proof's own fields and
    names both methods; an unusable proof combines with nothing."""
    rng = np.random.default_rng(0)
    safe = safe_region(SAMPLED).safe_mask
    for _ in range(200):
        a, b = (sorted(rng.choice(N, size=rng.integers(1, N), replace=False).tolist())
                for _ in range(2))
        pa = {**_proof("verified", a), "verified_U": [-1.0, 1.0], "verified_proof": "cell-lines",
              "verified_gamma": [[0.0, 1.0]]}
        pb = {**_proof("verified", b), "verified_U": [-0.5, 0.5], "verified_method": "checker"}
        both = intersect_proofs(pa, pb, safe)
        got = [int(s.split("_")[1]) for s in both["verified_successors"]]
        assert sorted(got) == sorted(set(a) & set(b)), (a, b, got)
        assert set(got) <= set(a) and set(got) <= set(b)
        assert both["verified_method"] == both["verified_proof"] == "cell-lines+checker"
        base = pb if better_proof(pa, pb, safe) else pa
        assert both["verified_U"] == base["verified_U"]
        # the other proof's region is not taken for the base's
        assert both["verified_gamma"] == base.get("verified_gamma")
        assert intersect_proofs(pa, _proof("verified", b, leaves=True), safe) is None
        assert intersect_proofs(_proof("undecided", []), pb, safe) is None

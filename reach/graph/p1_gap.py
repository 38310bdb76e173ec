"""Where the certified P1 falls short of the sampled one: the *root* cells, and which proof to keep.

Glossary: the *sampled graph* uses each cell's sampled U and successors (unsound), the
*certified graph* only proven ones (``reach.results.summary.verified_graph``). A *candidate* is a cell
safe in the sampled P1 but unsafe in the certified P1. Most candidates are unsafe only because
a cell downstream of them is; the ones where the loss starts are the *roots*:

* a candidate that is not certified at all (no proof, undecided, left γ with the proven U, ...);
* a certified candidate with a verified successor that is unsafe in the certified graph and
  not among its sampled successors (its proven U is wider than the sampled one and its step
  reaches a cell the sampled step does not).

A certified candidate whose unsafe verified successors are all sampled successors is not a
root: those successors are candidates themselves (a sampled successor of a sampled-safe cell is
sampled-safe), so the loss starts further down. Roots are ordered by the number of candidates
that reach them backwards along certified edges (how much P1 proving them could unlock), ties
by id.

Nothing here decides soundness: the roots only say where proof effort goes. A cell holding two
proofs (each a proven U over its region, a sound reach step with it inside that region, sound
successors) may use either, both over-approximate the true loop from the cell; :func:`better_proof`
picks the one that costs P1 less, and when both are usable :func:`intersect_proofs` uses the
intersection of their successors, which is sound as well (its docstring).
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from reach.graph.cell_graph import CellGraph, safe_region
from reach.base.cells import cell_numbers

__all__ = ["P1Gap", "p1_gap", "proof_is_usable", "better_proof", "intersect_proofs",
           "proof_name"]


@dataclass(frozen=True)
class P1Gap:
    """The candidates (sampled-safe, certified-unsafe) and the roots among them, best first."""

    candidates: frozenset[int]
    roots: list[int]
    sampled_safe: int
    certified_safe: int


def p1_gap(sampled: CellGraph, certified: CellGraph) -> P1Gap:
    """The candidates and ordered roots of the two graphs of one run (module docstring)."""
    s_safe = safe_region(sampled).safe_mask
    c_safe = safe_region(certified).safe_mask
    candidates = frozenset(int(k) for k in np.flatnonzero(s_safe & ~c_safe))
    roots = [k for k in sorted(candidates) if _is_root(k, sampled, certified, c_safe)]
    preds: dict[int, list[int]] = {}
    for k in candidates:
        for m in certified.successors.get(k, []):
            if m in candidates and m != k:
                preds.setdefault(m, []).append(k)
    cone = {r: _cone_size(r, preds) for r in roots}
    roots.sort(key=lambda r: (-cone[r], r))
    return P1Gap(candidates, roots, int(s_safe.sum()), int(c_safe.sum()))


def _is_root(k: int, sampled: CellGraph, certified: CellGraph, c_safe: np.ndarray) -> bool:
    """Not certified, or a proven successor unsafe in the certified graph the sampled step
    does not reach."""
    if k in certified.unsafe:
        return True
    seen = set(sampled.successors.get(k, []))
    return any(not c_safe[m] and m not in seen for m in certified.successors.get(k, []))


def _cone_size(root: int, preds: dict[int, list[int]]) -> int:
    """Candidates reaching ``root`` backwards along certified edges, the root included."""
    seen = {root}
    queue = deque([root])
    while queue:
        for k in preds.get(queue.popleft(), []):
            if k not in seen:
                seen.add(k)
                queue.append(k)
    return len(seen)


def proof_is_usable(fields: dict) -> bool:
    """A proof the certified graph counts as safe-able: verified, its sets inside the grid."""
    return fields.get("verified_status") == "verified" and not fields.get("verified_leaves_grid",
                                                                          True)


def _rank(fields: dict, safe_mask: np.ndarray) -> tuple[bool, int, int]:
    """(usable, − successors unsafe in the current certified P1, − successors)."""
    succ = cell_numbers(fields.get("verified_successors") or [])
    return (proof_is_usable(fields), -sum(not safe_mask[m] for m in succ), -len(succ))


def better_proof(current: dict, other: dict, safe_mask: np.ndarray) -> bool:
    """Whether the cell should switch from proof ``current`` to proof ``other`` (verified
    fields of each): usable beats unusable, then fewer successors unsafe in the certified P1
    ``safe_mask``, then fewer successors; a tie keeps ``current``.

    Either choice is sound (module docstring): this only picks the one that costs P1 less."""
    return _rank(other, safe_mask) > _rank(current, safe_mask)


def proof_name(fields: dict) -> str:
    """The name a proof's fields give it (``cell-lines``, ``cell-bounds``, ``checker``, ...)."""
    return str(fields.get("verified_proof") or fields.get("verified_method") or "checker")


def intersect_proofs(current: dict, other: dict, safe_mask: np.ndarray) -> dict | None:
    """One cell's two usable proofs (verified fields of each) made one: the fields of the proof
    :func:`better_proof` picks, with ``verified_successors`` the cells both proofs' successors
    share and the method named ``"<current>+<other>"``; None unless both proofs are usable.

    Why this is sound: proof i shows that while the state is in its region γ_i the residual is
    in its proven U_i, and its sound reach step with u(t) ∈ U_i stays inside γ_i for the whole
    step; the true loop from the cell therefore never leaves γ_i, so it obeys U_i throughout and
    ends in proof i's final set F_i, inside the cells of its successors S_i. Both hold at once
    for the same trajectory, so it ends in F_1 ∩ F_2. The successors S_i list every cell F_i
    meets (``reach.engine.reach_step.successors``: the cells its box meets, less those a separating
    direction proves it misses), so an end state x lies in a cell — the one whose index is
    floor((x − low) / w), which meets both F_i at x, so both lists hold it — of S_1 ∩ S_2. The two proofs need not share
    γ, a, b or U: each argument stands alone. The kept U, γ and sets are one proof's own (every
    check that reads them checks one sound proof); only the successors, the graph's edges, are
    narrowed. Both proofs are inside the grid (usable), so the intersection is as well. An
    unusable proof narrows nothing here (conservative: the usable one alone is used then, by
    :func:`better_proof`).
    """
    if not (proof_is_usable(current) and proof_is_usable(other)):
        return None
    base, second = (other, current) if better_proof(current, other, safe_mask) else \
        (current, other)
    shared = set(cell_numbers(second.get("verified_successors") or []))
    succ = [s for s in (base.get("verified_successors") or []) if cell_numbers([s])[0] in shared]
    method = f"{proof_name(current)}+{proof_name(other)}"
    # the other proof's own fields that the base lacks read as absent, not as the base's
    return {**{k: None for k in second}, **base, "verified_successors": succ,
            "verified_method": method, "verified_proof": method}

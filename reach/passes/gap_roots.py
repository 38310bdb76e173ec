"""What the passes on the P1 gap's roots share (:mod:`reach.passes.sharpen`,
:mod:`reach.passes.tighten`): the rounds over the roots, their report, the budget check, the
run's metadata, and the run's graphs and gap as stored now.

The *roots* of the P1 gap are the certified cells whose proven step reaches an unsafe cell that
the sampled step does not (:mod:`reach.graph.p1_gap`). A pass on them runs in rounds: each
round's graph gives new roots, until none is left, the budget is spent or a round changes
nothing (then the graph, and so its roots, stay as they were). The pass's own work and its
single writer are the pass's; nothing here writes to the store."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from reach.graph.p1_gap import P1Gap, p1_gap
from reach.base.cells import models_by_cell
from checker.errors import InputError
from reach.store.run_store import RunStore
from reach.graph.stored_graphs import sampled_and_certified_graphs

__all__ = ["GapRootsReport", "check_budget", "certified_run_meta", "run_rounds", "stored_gap"]


@dataclass
class GapRootsReport:
    """What one call of a pass on the gap's roots did (``tried``: cells tried now;
    ``earlier``: cells tried by an earlier call, which count against the budget)."""

    tried: int = 0
    earlier: int = 0
    rounds: int = 0
    roots_left: int = 0        # roots not tried when the call ended (budget spent)
    sampled_p1_percent: float = 0.0
    p1_before_percent: float = 0.0
    p1_after_percent: float = 0.0
    seconds: float = 0.0
    per_round: list[dict] = field(default_factory=list)


def run_rounds(rep: GapRootsReport, n_cells: int, max_cells: int,
               state: Callable[[], tuple[dict[int, dict], P1Gap]],
               is_tried: Callable[[dict], bool], eligible: Callable[[dict], bool],
               run_round: Callable[[dict[int, dict], list[int]], tuple[bool, dict]]) -> None:
    """The rounds of a pass on the gap's roots, at most ``max_cells`` cells tried in all.

    ``state()``: the stored models by cell and their gap now; ``is_tried(model)``: the cell
    holds this pass's record (an earlier call's counts against the budget); ``eligible(model)``:
    a root this pass can work on; ``run_round(models, batch)``: the pass on ``batch`` (its
    writer stores each cell), returning whether the graph changed and the round's counts."""
    first = True
    while True:
        models, gap = state()
        tried = {k for k, m in models.items() if is_tried(m)}
        if first:
            rep.earlier, first = len(tried), False
            rep.sampled_p1_percent = 100.0 * gap.sampled_safe / n_cells
            rep.p1_before_percent = 100.0 * gap.certified_safe / n_cells
        rep.p1_after_percent = 100.0 * gap.certified_safe / n_cells
        roots = [k for k in gap.roots if k not in tried and eligible(models[k])]
        budget = max_cells - len(tried)
        rep.roots_left = len(roots)
        if not roots or budget <= 0:
            break
        batch = roots[:budget]
        changed, counts = run_round(models, batch)
        rep.rounds += 1
        rep.per_round.append({"roots": len(roots), "tried": len(batch), **counts,
                              "p1_percent_at_start": rep.p1_after_percent})
        if not changed:
            # the graph is unchanged: its roots are the ones just tried (or cut by the
            # budget, which is spent then)
            rep.roots_left = len(roots) - len(batch)
            break


def check_budget(max_cells: object, name: str, flag: str, example: int) -> None:
    """A pass's cell budget must be an integer >= 0 (one-line error naming ``flag``)."""
    if not (isinstance(max_cells, int) and not isinstance(max_cells, bool) and max_cells >= 0):
        raise InputError(f"{name} must be an integer >= 0, got {max_cells!r}", where=flag,
                         fix=f"e.g. {flag} {example}")


def certified_run_meta(store: RunStore) -> dict:
    """The run's metadata; an error when the folder holds no run yet."""
    meta = store.meta()
    if "options_hash" not in meta:
        raise InputError("the run has no metadata yet", file=store.path,
                         fix="run `reach certify RUN` first")
    return meta


def stored_gap(store: RunStore, meta: dict, n_cells: int) -> tuple[dict[int, dict], P1Gap]:
    """The stored cell models by cell and the P1 gap of their sampled and certified graphs."""
    models = models_by_cell(store.cells(meta["options_hash"]))
    sampled, certified = sampled_and_certified_graphs(n_cells, models)
    return models, p1_gap(sampled, certified)

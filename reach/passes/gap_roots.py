"""What the passes on the P1 gap's roots share (``reach.passes.sharpen``, ``reach.passes.tighten``): the
budget check, the run's metadata, and the run's graphs and gap as stored now.

A helper of those drivers (it reads the store; nothing here writes)."""
from __future__ import annotations

from reach.graph.p1_gap import P1Gap, p1_gap
from reach.base.cells import models_by_cell
from checker.errors import InputError
from reach.store.run_store import RunStore
from reach.graph.stored_graphs import sampled_and_certified_graphs

__all__ = ["check_budget", "certified_run_meta", "stored_gap"]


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

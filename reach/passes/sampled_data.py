"""The sampled-data pass: each certified cell's proof extended to every sampling period ≤ H.

A driver (the argument and the per-cell work are :mod:`reach.engine.proofs.sampled_data`): it
reads a certified run's proofs (the ``verified_*`` fields of the cells certified at ∞ Hz), bounds
each cell's speed over its region, takes the hull over the cells whose region meets each box
(the past's speed), grows a region that the past or the reach set leaves (U proven again
there from the run's sound cell bounds, at most ``gamma_retries`` times per round), and stores
each cell's outcome at one (H, D) beside its ∞ Hz fields, in the
cell's ``sampled_data`` record under the question's tag (``H=0.05,D=0``); the ∞ Hz fields are
never written. For a system with a time-window property each certified cell's record also
keeps its step's sets with U_λ per sub-interval (``time_boxes``), and the question's metadata
the property falsified with the network sampled at periods ≤ H
(``reach.results.sampled_data.falsify_sampled``), so ``reach summary`` answers it per H.
H = D = 0 is the ∞ Hz proof itself and is never computed or stored.

Idempotent: when every certified cell's record of this tag carries this pass's hash nothing is
computed; otherwise every cell is (they depend on each other's regions; a few seconds);
the hash covers the run's options, the network, the reach options, the question and a digest of
every certified cell's proof (the past's speed of a cell reads its neighbours' proofs), so a
changed proof anywhere recomputes the question. One transaction per chunk of cells.
"""
from __future__ import annotations

import json
import os
import time
from dataclasses import dataclass

import numpy as np

from checker.errors import InputError
from reach.base.cells import CellRecord, cell_name, cell_number, models_by_cell
from reach.base.options import pass_hash_of
from reach.base.reach_options import ReachOptions
from reach.engine.proofs.sampled_data import ProvenCell, SampledDataOptions, sampled_cells
from reach.passes.scaffold import require_one_output
from reach.runner import RunLock
from reach.store.run_store import RunStore
from reach.systems.registry import build_system

__all__ = ["SAMPLED_FIELD", "SampledDataReport", "proven_cell", "sampled_data_run"]

METHOD = "sampled-data"
SAMPLED_FIELD = "sampled_data"        # per cell: {tag: {"hash", "status", "U", "hold", ...}}


@dataclass
class SampledDataReport:
    """What one call did for one (H, D)."""

    tag: str
    computed: int
    skipped: int
    seconds: float
    counts: dict


def is_certified(m: dict) -> bool:
    """The ∞ Hz certified status (``reach.results.certified``): proven and inside the grid."""
    return m.get("verified_status") == "verified" and not m.get("verified_leaves_grid", True)


def proven_cell(m: dict) -> ProvenCell:
    """A certified cell's ∞ Hz proof from its stored fields (the refit model when it has one)."""
    refit = m.get("verified_slope") is not None
    return ProvenCell(cell_number(m["id"]), np.asarray(m["box"], dtype=float),
                      np.asarray(m.get("verified_gamma") or m["gamma"], dtype=float),
                      np.asarray(m["verified_slope"] if refit else m["slope"], dtype=float),
                      float(m["verified_intercept"] if refit else m["intercept"]),
                      (float(m["verified_U"][0]), float(m["verified_U"][1])))


def _proofs_digest(cells: list[ProvenCell]) -> str:
    rows = [[c.k, c.gamma.tolist(), c.slope.tolist(), c.intercept, list(c.residual_bounds)]
            for c in cells]
    return pass_hash_of([json.dumps(rows)])


def _prover(run_dir: str, meta: dict, system):
    """U over a grown region from the run's sound cell bounds (every certify bounds folder,
    their per-cell intersection and tighter lines: each sound on its own); None without any."""
    from reach.engine.proofs.bounded_u import proven_u
    from reach.store.bounds import merge_sound_bounds_and_lines

    names = ("bounds-1hz", "bounds-loose", "bounds-refined",
             f"bounds-{system.certify_bounds_hz:g}hz")
    runs = sorted({os.path.join(run_dir, n) for n in names
                   if os.path.isfile(os.path.join(run_dir, n, "reach.sqlite"))})
    if not runs:
        return None
    bounds, lines, _ = merge_sound_bounds_and_lines(runs, meta, system)

    def prove(gamma, slope, intercept):
        return proven_u(system, gamma, slope, intercept, bounds, lines or None)[0]
    return prove


def _falsification(system, meta: dict, old: dict | None,
                   options: SampledDataOptions) -> dict | None:
    """The property falsified with the network sampled at periods ≤ H (kept when the stored
    one is of the same network and H): a counterexample needs no proof effort to read."""
    from reach.results.sampled_data import falsify_sampled     # onnxruntime only when needed

    if old is not None and old.get("network_sha256") == meta.get("network_sha256") and \
            old.get("max_period_s") == options.max_period_s:
        return old
    return falsify_sampled(system, meta["network"], options.max_period_s)


def sampled_data_run(run_dir: str, options: SampledDataOptions,
                     gamma_retries: int = 4) -> SampledDataReport:
    """Compute (or resume) the cells of a certified run at one (H, D) (module docstring)."""
    t0 = time.perf_counter()
    if options.lag_s == 0.0:
        raise InputError("H = D = 0 is the ∞ Hz analysis itself", where="--max-period",
                         fix="give a period > 0 (the ∞ Hz figures are `reach summary`'s)")
    with RunStore.open(run_dir) as store, RunLock(run_dir):
        meta = store.meta()
        if "options_hash" not in meta:
            raise InputError("the run has no cells yet", file=store.path,
                             fix="run `reach certify RUN` first")
        system = build_system(meta["system"], tuple(meta["grid"]))
        require_one_output(system, "the sampled-data proof", "--max-period",
                           "leave out --max-period")
        models = models_by_cell(store.cells(meta["options_hash"]))
        proven = [proven_cell(m) for _, m in sorted(models.items()) if is_certified(m)]
        if not proven:
            raise InputError("no cell of this run is certified", file=store.path,
                             fix="run `reach certify RUN` first")
        reach_options = ReachOptions(**meta.get("reach_options", {}))
        digest = pass_hash_of([METHOD, meta.get("options_hash"), meta.get("network_sha256"),
                               options.to_dict(), meta.get("reach_options", {}),
                               _proofs_digest(proven), gamma_retries]
                              + (["time-boxes"] if system.time_property is not None else []))
        tag = options.tag
        todo = [c for c in proven
                if ((models[c.k].get(SAMPLED_FIELD) or {}).get(tag) or {}).get("hash") != digest]
        counts: dict[str, int] = {}
        if todo:            # the cells depend on each other (V_past): all of them, or none
            todo = proven
            res = sampled_cells(system, proven, options, reach_options,
                                _prover(run_dir, meta, system), gamma_retries)
            recs = []
            for c, r in zip(proven, res):
                old = dict(models[c.k].get(SAMPLED_FIELD) or {})
                old[tag] = {**r.to_record(), "successors": [cell_name(s) for s in r.successors],
                            "hash": digest}
                recs.append(CellRecord(c.k, {SAMPLED_FIELD: old}))
                counts[r.status.value] = counts.get(r.status.value, 0) + 1
            store.update_records(recs)
        done = dict(meta.get(SAMPLED_FIELD) or {})
        entry = {**options.to_dict(), "hash": digest}
        if system.time_property is not None:
            entry["property_falsification"] = _falsification(
                system, meta, (done.get(tag) or {}).get("property_falsification"), options)
        done[tag] = entry
        store.set_meta({SAMPLED_FIELD: done})
    return SampledDataReport(tag, len(todo), len(proven) - len(todo),
                             time.perf_counter() - t0, counts)

"""`reach verify RUN --u-from-bounds BOUNDS_RUN`: verified U from stored sound control bounds.

Front-end-side driver of :mod:`reach.algorithms.bounded_u` (it touches the store, STYLE §1).
BOUNDS_RUN is a ``reach run --hz F --control-bounds sound`` run of the same network and grid;
its per-cell bounds [φ_lo, φ_hi] give each cell of RUN a sound U over its γ without a verifier
query. Results go into the same fields as the checker pass (``verified_U``, ``verified_status``,
``verified_successors``, ...), plus ``verified_method = "cell-bounds"``, so ``reach summary``,
``reach table`` and the report read them unchanged. Resumable: a cell whose ``verified_hash``
equals this pass's hash is skipped; ``--workers N`` farms cells to processes.
"""
from __future__ import annotations

import hashlib
import json
import multiprocessing as mp
import time
from typing import Any, Iterator

from reach.algorithms.bounded_u import BoundedUOptions, verify_cell_from_bounds
from reach.algorithms.reachability import ReachOptions
from reach.algorithms.time_property import compact_time_boxes
from reach.algorithms.verified_step import VerifiedStatus
from reach.errors import InputError
from reach.store import RunStore
from reach.worker_exit import exit_with_parent

__all__ = ["METHOD", "load_sound_bounds", "merge_sound_bounds", "bounds_pass_hash",
           "verify_run_from_bounds"]

METHOD = "cell-bounds"


def load_sound_bounds(bounds_run: str, meta: dict) -> tuple[dict[int, tuple[float, float]], str]:
    """(cell -> sound [φ_lo, φ_hi], the bounds run's options hash), checked against ``meta``."""
    with RunStore.open(bounds_run) as st:
        other = st.meta()
        models = list(st.cells(other.get("options_hash")))
    if other.get("control_bounds_mode") != "sound":
        raise InputError("--u-from-bounds needs SOUND control bounds; this run has "
                         f"{other.get('control_bounds_mode') or 'none'} (sampled bounds are "
                         "not sound)", file=bounds_run,
                         fix="give a run made by `reach run --hz F --control-bounds sound`")
    for key in ("system", "grid", "network_sha256"):
        if other.get(key) != meta.get(key):
            raise InputError(f"--u-from-bounds run has {key} {other.get(key)}, this run "
                             f"{meta.get(key)}", file=bounds_run,
                             fix="give a bounds run of the same network and grid")
    bounds = {int(m["id"].split("_")[1]): (float(m["control_bounds"][0]),
                                          float(m["control_bounds"][1]))
              for m in models if m.get("control_bounds") is not None}
    return bounds, str(other.get("options_hash"))


def merge_sound_bounds(runs: list[str], meta: dict) -> tuple[dict[int, tuple[float, float]], str]:
    """Per-cell intersection of the sound bounds of several bounds runs, and a joint hash.

    Each run's interval contains every network value of the cell (over cell × latents), so
    their intersection does too: a run refined with a larger budget on some cells tightens
    those cells and leaves the others as they are. An empty intersection can only come from an
    unsound bound and is an error, never silently used."""
    merged: dict[int, tuple[float, float]] = {}
    hashes = []
    for run in runs:
        bounds, digest = load_sound_bounds(run, meta)
        # with its cell count: a bounds run resumed to more cells makes the pass redo its cells
        hashes.append(f"{digest}/{len(bounds)}")
        for k, (lo, hi) in bounds.items():
            if k in merged:
                lo, hi = max(lo, merged[k][0]), min(hi, merged[k][1])
                if lo > hi:
                    raise InputError(f"the sound bounds of cell_{k} do not overlap across the "
                                     "--u-from-bounds runs (one of them is not sound)",
                                     file=run, fix="recompute that run's control bounds")
            merged[k] = (lo, hi)
    return merged, "+".join(sorted(hashes)) if len(hashes) > 1 else hashes[0]


def bounds_pass_hash(meta: dict, bounds_hash: str, options: BoundedUOptions) -> str:
    """Hash of everything this pass's fields depend on."""
    blob = json.dumps([METHOD, meta.get("options_hash"), meta.get("network_sha256"), bounds_hash,
                       options.to_dict()], sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


_W: dict[str, Any] = {}


def _init(meta: dict, bounds: dict, options: BoundedUOptions) -> None:
    """Load the system and options once per process."""
    exit_with_parent()
    from reach.pipeline import build_system

    _W.update(system=build_system(meta["system"], tuple(meta["grid"])), bounds=bounds,
              options=options, reach_options=ReachOptions(**meta.get("reach_options", {})))


def _work(item: tuple[int, dict]) -> Any:
    """One cell: its VerifiedCell."""
    k, model = item
    cell = verify_cell_from_bounds(_W["system"], k, model, _W["bounds"], _W["reach_options"],
                                   _W["options"])
    rr = cell.reach
    if _W["system"].time_property is not None and rr is not None and rr.ok:
        cell.time_boxes = compact_time_boxes(rr.interval_boxes, rr.step_s, _W["system"].step_s)
    return cell


def verify_run_from_bounds(run_dir: str, bounds_run: str | list[str], cells: list[int] | None,
                           options: BoundedUOptions | None = None, workers: int = 1,
                           progress: bool = True, keep_hashes: frozenset[str] = frozenset()):
    """Give (or resume giving) the requested cells of a run a U from sound cell bounds
    (several bounds runs: their per-cell intersection, :func:`merge_sound_bounds`).

    Cells whose verified fields carry a hash in ``keep_hashes`` (another pass's, e.g. the
    checker fallback's) are left as they are and counted as done."""
    from reach.verify_pass import VerifyReport, select_cells

    options = options or BoundedUOptions()
    if workers < 1:
        raise InputError(f"--workers must be >= 1, got {workers}", where="--workers",
                         fix="e.g. --workers 2")
    t0 = time.perf_counter()
    with RunStore.open(run_dir) as store:
        meta = store.meta()
        if "options_hash" not in meta or meta.get("method") == "fixed-frequency":
            raise InputError("not an ∞ Hz run (or no metadata yet)", file=store.path,
                             fix="give a run made by `reach run` without --hz")
        bounds, bounds_hash = merge_sound_bounds(
            [bounds_run] if isinstance(bounds_run, str) else list(bounds_run), meta)
        digest = bounds_pass_hash(meta, bounds_hash, options)
        models, wanted, todo = select_cells(store, meta, cells, digest)
        todo = [k for k in todo if models[k].get("verified_hash") not in keep_hashes]
        counts: dict[str, int] = {s.value: 0 for s in VerifiedStatus}
        from tqdm import tqdm
        bar = tqdm(total=len(todo), unit="cell", desc="verify (cell bounds)",
                   disable=not progress)
        items = [(k, models[k]) for k in todo]
        grew = 0
        try:
            if workers == 1:
                _init(meta, bounds, options)
                grew = _drain(map(_work, items), store, digest, counts, bar)
            else:
                with mp.get_context("spawn").Pool(workers, _init,
                                                  (meta, bounds, options)) as pool:
                    grew = _drain(pool.imap_unordered(_work, items, chunksize=16), store,
                                  digest, counts, bar)
        finally:
            bar.close()
    return VerifyReport(len(todo), len(wanted) - len(todo), time.perf_counter() - t0, counts,
                        grew, 0)


def _drain(results: Iterator, store: RunStore, digest: str, counts: dict, bar: Any) -> int:
    """Store each cell's verified fields in its own transaction; how many U changed."""
    grew = 0
    for r in results:
        store.update_cell(r.k, **r.fields(digest), verified_method=METHOD)
        counts[r.status.value] += 1
        grew += int(r.grew)
        bar.update(1)
    return grew

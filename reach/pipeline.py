"""The ∞ Hz run: every requested cell through ``cell_step``, results into the run store.

This is the only algorithm-side module that touches the store (STYLE §1). It loads and checks
the network, opens/creates ``RUN/reach.sqlite``, skips the cells already stored with the same
options hash (so a killed run resumes where it stopped), farms chunks of cells out to
``workers`` processes (each loads the network once and evaluates it batched across the cells of
a chunk), and writes each finished cell in its own transaction from this process only.

The options hash covers everything that determines a cell's result: the system and grid, the
network file's sha256, :class:`PipelineOptions` and the reach engine's options.
"""
from __future__ import annotations

import hashlib
import multiprocessing as mp
import os
import time
from dataclasses import dataclass
from typing import Any, Iterator

from checker.errors import InputError as CheckerInputError
from checker.io.onnx_graph import Network, load_network
from reach.algorithms.graph import CellGraph, forward_reach, initial_cells, safe_region
from reach.algorithms.reachability import ReachOptions
from reach.errors import InputError
from reach.options import GraphOptions, PipelineOptions, options_hash, options_to_dict
from reach.rerun_check import check_rerun
from reach.store import RunStore
from reach.systems import SYSTEMS
from reach.systems.closed_loop import ClosedLoopSystem
from reach.worker_exit import exit_with_parent

__all__ = ["RunRequest", "RunReport", "load_controller", "run", "summarize", "PAPER_P1_PERCENT"]

PAPER_P1_PERCENT = 84.0   # the paper's ∞ Hz P1 safe share (its table)


@dataclass(frozen=True)
class RunRequest:
    """The question: which network, system, grid and cells, where to store, how many workers."""

    network_path: str
    run_dir: str
    cells: list[int] | None = None          # None = all cells
    workers: int = 1
    system: str = "taxinet"
    grid_shape: tuple[int, ...] = (128, 128)
    chunk_cells: int = 32                   # cells per batched network / reach call (no effect
                                            # on results: each cell has its own random stream)
    recompute: bool = False                 # allowed to leave cells of other options stale


@dataclass(frozen=True)
class RunReport:
    """What one ``run`` call did."""

    computed: int
    skipped: int
    seconds: float
    evaluations: int


def build_system(name: str, grid_shape: tuple[int, ...]) -> ClosedLoopSystem:
    """The registered system ``name`` on a grid of ``grid_shape`` cells."""
    if name not in SYSTEMS:
        raise InputError(f"unknown system {name!r}", where="--system",
                         fix="one of " + ", ".join(sorted(SYSTEMS)))
    return SYSTEMS[name](tuple(grid_shape))


def load_controller(path: str, system: ClosedLoopSystem) -> Network:
    """Load the ONNX network and check it fits the system's contract (inputs, one output)."""
    try:
        net = load_network(path)
    except CheckerInputError as exc:
        raise InputError(exc.message, file=exc.file, where=exc.where, fix=exc.fix) from None
    need = system.contract.n_inputs
    if net.n_inputs != need or net.n_outputs != 1:
        raise InputError(f"network has {net.n_inputs} inputs and {net.n_outputs} outputs; "
                         f"the {system.name} loop needs {need} inputs and 1 output", file=path,
                         fix="give the controller network of this system")
    return net


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


# -- worker side ------------------------------------------------------------------------------
_WORKER: dict[str, Any] = {}   # per worker process: the loaded system, network and options


def _init_worker(req: RunRequest, options: PipelineOptions, reach_options: ReachOptions,
                 threads: int) -> None:
    """Load the system and the network once per worker process."""
    exit_with_parent()
    import torch

    from reach.algorithms.network_eval import NetworkEvaluator

    torch.set_num_threads(threads)
    system = build_system(req.system, req.grid_shape)
    _WORKER.update(system=system, options=options, reach_options=reach_options,
                   network=NetworkEvaluator(load_controller(req.network_path, system)))


def _work(cells: list[int]) -> list[tuple[int, dict, dict]]:
    """Process one chunk in a worker: [(k, model, stats)]."""
    from reach.algorithms.cell_step import process_cells

    w = _WORKER
    results = process_cells(w["system"], w["network"], cells, w["options"], w["reach_options"])
    return [(r.k, r.model(), r.stats()) for r in results]


def _chunks(cells: list[int], size: int) -> Iterator[list[int]]:
    for s in range(0, len(cells), size):
        yield cells[s:s + size]


# -- parent side ------------------------------------------------------------------------------
def _check_meta(store: RunStore, meta: dict) -> None:
    """A store made for another system or grid cannot be reused (cell ids would differ)."""
    old = store.meta()
    for key in ("system", "grid"):
        if key in old and old[key] != meta[key]:
            raise InputError(f"this run folder holds {key} {old[key]}, not {meta[key]}",
                             file=store.path, fix="use another --out folder")


def run(req: RunRequest, options: PipelineOptions, reach_options: ReachOptions,
        progress: bool = True) -> RunReport:
    """Compute (or resume) the cells of ``req`` into its store; returns what was done."""
    if req.workers < 1:
        raise InputError(f"--workers must be >= 1, got {req.workers}", where="--workers",
                         fix="e.g. --workers 2")
    if req.chunk_cells < 1:
        raise InputError(f"--chunk-cells must be >= 1, got {req.chunk_cells}",
                         where="--chunk-cells", fix="e.g. --chunk-cells 32")
    system = build_system(req.system, req.grid_shape)
    load_controller(req.network_path, system)             # fail fast, in the parent
    cells = list(range(system.grid.n_cells)) if req.cells is None else list(req.cells)
    sha = _sha256(req.network_path)
    digest = options_hash(req.system, list(req.grid_shape), sha, options, reach_options)
    meta = {"system": req.system, "grid": list(req.grid_shape),
            "network": os.path.abspath(req.network_path), "network_sha256": sha,
            "options": options_to_dict(options), "reach_options": options_to_dict(reach_options),
            "options_hash": digest}
    t0 = time.perf_counter()
    with RunStore.open(req.run_dir, create=True) as store:
        _check_meta(store, meta)
        done = store.done_cells(digest)
        check_rerun(store.meta(), meta, store.n_cells() - len(done), req.recompute, store.path)
        store.set_meta(meta)
        todo = [k for k in cells if k not in done]
        evaluations = 0
        bar = _progress(len(todo), progress)
        threads = max(1, (os.cpu_count() or 1) // req.workers)
        init = (req, options, reach_options, threads)
        try:
            if req.workers == 1:
                _init_worker(*init)
                results: Iterator = map(_work, _chunks(todo, req.chunk_cells))
                evaluations = _drain(results, store, digest, bar)
            else:
                ctx = mp.get_context("spawn")
                with ctx.Pool(req.workers, initializer=_init_worker, initargs=init) as pool:
                    results = pool.imap_unordered(_work, _chunks(todo, req.chunk_cells))
                    evaluations = _drain(results, store, digest, bar)
        finally:
            bar.close()
    return RunReport(computed=len(todo), skipped=len(cells) - len(todo),
                     seconds=time.perf_counter() - t0, evaluations=evaluations)


def _drain(results: Iterator, store: RunStore, digest: str, bar: Any) -> int:
    """Write each finished cell in its own transaction; returns the network evaluations."""
    evaluations = 0
    for chunk in results:
        for k, model, stats in chunk:
            store.put_cell(k, model, digest, stats)
            evaluations += int(stats.get("evaluations", 0))
        bar.update(len(chunk))
    return evaluations


def _progress(total: int, enabled: bool) -> Any:
    """A tqdm bar on stderr (disabled when not wanted)."""
    from tqdm import tqdm

    return tqdm(total=total, unit="cell", desc="reach", disable=not enabled, smoothing=0.05)


def summarize(run_dir: str, graph_options: GraphOptions | None = None) -> dict:
    """Cells done, P1 and P2 of a run, read from its store (cells of the current hash only)."""
    graph_options = graph_options or GraphOptions()
    with RunStore.open(run_dir) as store:
        meta = store.meta()
        if "options_hash" not in meta:
            raise InputError("the run has no metadata yet", file=store.path,
                             fix="run `reach run --out RUN` first")
        system = build_system(meta["system"], tuple(meta["grid"]))
        digest = meta["options_hash"]
        models = list(store.cells(digest))
        stats = list(store.all_stats(digest))
        stale = store.n_cells() - len(models)
    grid = system.grid
    from reach.verify_pass import verified_summary   # P1/P2 on the verified-U graph, if any
    verified = verified_summary(run_dir, graph_options)
    graph = CellGraph.from_models(grid, models)
    p1 = safe_region(graph)
    p2 = forward_reach(graph, initial_cells(grid, graph_options), graph_options)
    return {
        "run": run_dir, "system": meta["system"], "grid": meta["grid"],
        "network": meta["network"], "network_sha256": meta["network_sha256"],
        "options_hash": digest, "cells_total": grid.n_cells, "cells_done": len(models),
        "cells_stale": stale,
        "unresolved": sum(m["status"] != "ok" for m in models),
        "leaves_grid": sum(bool(m["leaves_grid"]) for m in models),
        "evaluations": sum(int(s.get("evaluations", 0)) for s in stats),
        "cell_seconds": sum(float(s.get("seconds", 0.0)) for s in stats),
        "p1": {"safe_cells": p1.safe, "safe_percent": p1.percent,
               "paper_safe_percent": PAPER_P1_PERCENT,
               "complete": len(models) == grid.n_cells},
        "p2": {"initial_box": [list(b) for b in graph_options.p2_initial_box],
               "steps": graph_options.p2_steps, "cells_per_step": p2.cells_per_step,
               "converged": p2.converged, "converged_step": p2.converged_step,
               "reaches_unsafe": p2.reaches_unsafe, "first_unsafe_step": p2.first_unsafe_step},
        "verified": verified,
    }

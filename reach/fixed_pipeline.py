"""A fixed-frequency run (`reach run --hz F`): control bounds, one period per cell, the store.

The baseline's counterpart of ``reach/pipeline.py`` (which stays the ∞ Hz run). Per chunk of
cells: the control interval [φ_min, φ_max] of each cell over cell × latents
(``algorithms/control_bounds``, SOUND by default, SAMPLED = the paper's, unsound), then the held
control over one period 1/F (``algorithms/fixed_frequency``); each cell goes to
``RUN/reach.sqlite`` in its own transaction (team interface #1, ``control_bounds`` filled), so a
killed run resumes. The run's metadata records ``hz``, the control-bound mode and the options, and
``wall_seconds`` accumulated over the calls that computed cells.

Only this module and the front ends touch the store (STYLE §1).
"""
from __future__ import annotations

import multiprocessing as mp
import os
import time
from typing import Any, Iterator

import numpy as np

from reach.algorithms.block_bab import block_order
from reach.algorithms.control_bounds import (ControlBoundsMode, ControlBoundsOptions,
                                             compute_control_bounds, network_bounder)
from reach.algorithms.fixed_frequency import FixedFrequencyOptions, fixed_frequency_cell
from reach.algorithms.reachability import ReachOptions
from reach.errors import InputError
from reach.options import options_hash, options_to_dict
from reach.pipeline import RunReport, RunRequest, _sha256, build_system, load_controller
from reach.rerun_check import check_rerun
from reach.store import RunStore
from reach.worker_exit import exit_with_parent

__all__ = ["run_fixed", "cached_bounds"]

_W: dict[str, Any] = {}


def _init(req: RunRequest, ff: FixedFrequencyOptions, cb: ControlBoundsOptions,
          ro: ReachOptions, threads: int, cached: dict | None = None,
          engine: str = "auto") -> None:
    """Per worker: system, network evaluator, bounder."""
    exit_with_parent()
    import torch

    from reach.algorithms.network_eval import NetworkEvaluator

    torch.set_num_threads(threads)
    system = build_system(req.system, req.grid_shape)
    net = load_controller(req.network_path, system)
    _W.update(system=system, ev=NetworkEvaluator(net), ff=ff, cb=cb, ro=ro, cached=cached or {},
              bounder=network_bounder(net, engine) if cb.mode is ControlBoundsMode.SOUND else None)


def _work(cells: list[int]) -> list[tuple[int, dict, dict]]:
    """One chunk: control bounds (batched), then one period per cell."""
    w = _W
    t0 = time.perf_counter()
    todo = [k for k in cells if k not in w["cached"]]
    got = {}
    if todo:
        b = compute_control_bounds(w["system"], w["ev"], np.array(todo), w["cb"], w["bounder"])
        got = {k: (float(b.lo[i]), float(b.hi[i]), float(b.sampled_lo[i]),
                   float(b.sampled_hi[i]), bool(b.converged[i])) for i, k in enumerate(todo)}
    t_cb = (time.perf_counter() - t0) / max(1, len(cells))
    out = []
    grid, sound = w["system"].grid, w["cb"].mode is ControlBoundsMode.SOUND
    for k in cells:
        t1 = time.perf_counter()
        lo, hi, s_lo, s_hi, conv = w["cached"].get(k) or got[k]
        res = fixed_frequency_cell(w["system"], k, (lo, hi), w["ff"], w["ro"])
        model = res.model(grid.index_of(k), sound)
        model["control_bounds_converged"] = conv
        model["control_bounds_sampled"] = [s_lo, s_hi]
        stats = {"seconds": t_cb + time.perf_counter() - t1, "message": res.message}
        out.append((k, model, stats))
    return out


def cached_bounds(run_dir: str, meta: dict, cb: ControlBoundsOptions) -> dict:
    """Control bounds stored by another fixed-frequency run of the same network, grid, options.

    Bounds depend only on the network, the cell and the control-bound options (not on the
    frequency), so they are reused as they are; anything else is an InputError.
    """
    with RunStore.open(run_dir) as st:
        other = st.meta()
        models = list(st.cells(other.get("options_hash")))
    for key in ("system", "grid", "network_sha256"):
        if other.get(key) != meta[key]:
            raise InputError(f"--control-bounds-from run has {key} {other.get(key)}, this run "
                             f"{meta[key]}", file=run_dir, fix="give a run of the same network "
                             "and grid")
    if other.get("options", {}).get("control_bounds") != options_to_dict(cb):
        raise InputError("--control-bounds-from run used other control-bound options",
                         file=run_dir, fix="use the same --control-bounds/--cb-* flags")
    return {int(m["id"].split("_")[1]): (*m["control_bounds"], *m["control_bounds_sampled"],
                                         bool(m["control_bounds_converged"]))
            for m in models if m.get("control_bounds") is not None}


def run_fixed(req: RunRequest, ff: FixedFrequencyOptions, cb: ControlBoundsOptions,
              ro: ReachOptions, chunk_cells: int = 64, progress: bool = True,
              bounds_from: str | None = None, engine: str = "auto") -> RunReport:
    """Compute (or resume) a fixed-frequency run into ``req.run_dir``.

    ``bounds_from``: a fixed-frequency run whose stored control bounds are reused (the bounds do
    not depend on the frequency); cells it lacks are computed. ``engine``: the sound bounder's
    engine (``control_bounds.BOUNDER_ENGINES``; speed only, the bounds are the same).
    """
    if req.workers < 1:
        raise InputError(f"--workers must be >= 1, got {req.workers}", where="--workers",
                         fix="e.g. --workers 2")
    system = build_system(req.system, req.grid_shape)
    load_controller(req.network_path, system)
    cells = list(range(system.grid.n_cells)) if req.cells is None else list(req.cells)
    sha = _sha256(req.network_path)
    digest = options_hash("fixed-frequency", req.system, list(req.grid_shape), sha, ff, cb, ro)
    meta = {"system": req.system, "grid": list(req.grid_shape),
            "network": os.path.abspath(req.network_path), "network_sha256": sha,
            "method": "fixed-frequency", "hz": float(ff.hz),
            "control_bounds_mode": cb.mode.value,
            "options": {"fixed_frequency": options_to_dict(ff),
                        "control_bounds": options_to_dict(cb)},
            "reach_options": options_to_dict(ro), "options_hash": digest}
    t0 = time.perf_counter()
    with RunStore.open(req.run_dir, create=True) as store:
        old = store.meta()
        for key in ("system", "grid", "hz"):
            if key in old and old[key] != meta[key]:
                raise InputError(f"this run folder holds {key} {old[key]}, not {meta[key]}",
                                 file=store.path, fix="use another --out folder")
        done = store.done_cells(digest)
        check_rerun(old, meta, store.n_cells() - len(done), req.recompute, store.path)
        store.set_meta(meta)
        todo = [k for k in cells if k not in done]
        threads = max(1, (os.cpu_count() or 1) // req.workers)
        cached = cached_bounds(bounds_from, meta, cb) if bounds_from else {}
        init = (req, ff, cb, ro, threads, cached, engine)
        # the cells of a block (ControlBoundsOptions.block_side) share one BaB tree only
        # within a chunk: order them block by block (chunks hold whole blocks: 64 = 16 x 4)
        todo = block_order(todo, system.grid, cb.block_side)
        chunks = [todo[s:s + chunk_cells] for s in range(0, len(todo), chunk_cells)]
        bar = _bar(len(todo), progress, ff.hz)
        try:
            if req.workers == 1:
                _init(*init)
                _drain(map(_work, chunks), store, digest, bar)
            else:
                with mp.get_context("spawn").Pool(req.workers, _init, init) as pool:
                    _drain(pool.imap_unordered(_work, chunks), store, digest, bar)
        finally:
            bar.close()
            if todo:
                prev = float(store.meta().get("wall_seconds", 0.0))
                store.set_meta({"wall_seconds": prev + time.perf_counter() - t0,
                                "workers": req.workers})
    return RunReport(computed=len(todo), skipped=len(cells) - len(todo),
                     seconds=time.perf_counter() - t0, evaluations=0)


def _drain(results: Iterator, store: RunStore, digest: str, bar: Any) -> None:
    """Write each finished cell in its own transaction."""
    for chunk in results:
        for k, model, stats in chunk:
            store.put_cell(k, model, digest, stats)
        bar.update(len(chunk))


def _bar(total: int, enabled: bool, hz: float) -> Any:
    """tqdm progress bar on stderr."""
    from tqdm import tqdm

    return tqdm(total=total, unit="cell", desc=f"reach {hz:g} Hz", disable=not enabled,
                smoothing=0.05)


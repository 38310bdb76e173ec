"""`reach certify RUN --system NAME [--hz F]` for a system with a box property: falsify, then the
set chain (:mod:`reach.passes.set_chain`), its answer into the run's store.

The run folder holds one controller's answer: the continuous one (no ``--hz``) or the one held
at 1/F s. Its store has no cells; its metadata says ``method = set-chain``, the falsification
(:mod:`reach.results.property`) and the chain's result (``set_chain``), which ``reach summary
RUN --json`` turns into ``"property": {"answer": ...}``. A property already violated by a
replayed counterexample gets no chain (the answer is the counterexample's).
"""
from __future__ import annotations

import math
import time
from typing import Any, Callable

from checker.errors import InputError

__all__ = ["certify_chain", "METHOD"]

METHOD = "set-chain"


def _period(hz: float | None) -> float | None:
    """The held period of --hz F (None: the continuous controller)."""
    return None if hz is None or math.isinf(hz) else 1.0 / hz


def _check_folder(store: Any, system: Any, hz: float | None, sha: str) -> None:
    """InputError when the folder holds cells, another system's or controller's chain."""
    meta = store.meta()
    if store.n_cells():
        raise InputError("the folder holds cells of a cell-graph run", file=store.path,
                         fix="give a new RUN folder for the set chain")
    if meta.get("method") not in (None, METHOD):
        raise InputError(f"the folder holds a {meta['method']} run", file=store.path,
                         fix="give a new RUN folder for the set chain")
    if meta.get("method") == METHOD:
        held = meta.get("hz")
        same = meta.get("system") == system.name and meta.get("network_sha256") == sha and \
            held == (None if hz is None or math.isinf(hz) else hz)
        if not same:
            what = f"{meta.get('system')} " + ("continuous" if held is None else f"at {held:g} Hz")
            raise InputError(f"the folder holds the chain of {what} (or another network)",
                             file=store.path,
                             fix="give one RUN folder per system, network and --hz")


def certify_chain(req: Any, system: Any, chain_options: Any = None,
                  echo: Callable[[str], None] = lambda s: None) -> list:
    """Falsify, then prove by a set chain; the answer into ``req.run_dir``'s store."""
    from reach.base.options import options_hash
    from reach.certify.stage_report import StageReport
    from reach.passes.set_chain import META_KEY, ChainOptions, run_chain
    from reach.results import property as prop_report
    from reach.store.run_store import RunStore
    from reach.systems.inputs import file_sha256

    chain_options = chain_options or ChainOptions()
    hz = getattr(req, "hz", None)
    period = _period(hz)
    sha = file_sha256(req.network_path)
    with RunStore.open(req.run_dir, create=True) as store:
        _check_folder(store, system, hz, sha)
        store.set_meta({"system": system.name, "grid": list(system.grid.shape),
                        "network": req.network_path, "network_sha256": sha,
                        "method": METHOD, "hz": None if period is None else hz,
                        "options": chain_options.to_dict(),
                        "options_hash": options_hash(chain_options.to_dict(), period)})
    t0 = time.monotonic()
    echo("falsification with the network in the loop ("
         + ("continuous" if period is None else f"held every {period:g} s") + ")")
    fals = prop_report.falsify_for_run(system, req.network_path, period, run_dir=req.run_dir)
    prop_report.record(req.run_dir, fals)
    echo(prop_report.format_falsification(system, fals))
    reports = [StageReport("falsify", 1, 0, time.monotonic() - t0,
                           {"simulations": fals.get("simulations", 0)})]
    if fals.get("counterexample"):
        echo("the property is violated by a replayed counterexample: no chain is spent on it")
        with RunStore.open(req.run_dir) as store:
            store.set_meta({META_KEY: None})
        return reports
    t1 = time.monotonic()
    res = run_chain(system, req.network_path, period, req.run_dir, chain_options, echo=echo)
    with RunStore.open(req.run_dir) as store:
        store.set_meta({META_KEY: {**res.to_dict(), "period_s": period}})
    echo(f"set chain: {res.answer.upper()}: {res.reason}")
    reports.append(StageReport("set-chain", res.links, 0, time.monotonic() - t1,
                               {"pieces": res.pieces, "splits": res.splits,
                                "checker_rounds": res.checker_calls}))
    return reports

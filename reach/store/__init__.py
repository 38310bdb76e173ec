"""The results hub of a run folder (stdlib only, so ``vnngen`` reads cell models cheaply).

    run_store     :class:`RunStore`: ``RUN/reach.sqlite``, one row per cell, its contract
    lock          one writer per run folder
    rerun_check   a rerun with other options refused, naming what differs
    bounds        another run's stored sound control bounds, loaded and merged
"""
from __future__ import annotations

from reach.store.run_store import FORMAT, STORE_FILE, RunStore

__all__ = ["FORMAT", "STORE_FILE", "RunStore", "bounds", "lock", "rerun_check", "run_store"]

"""The checker's re-bloat of a run's stored cells on the run layer (one cell per task).

Shared by the passes that ask the checker for a cell's U: ``reach verify`` (:mod:`.verify`,
which stores the fields as they are) and the tightening stage (:mod:`.tighten`, which keeps
them beside the cell's other proof). The per-cell proof is
:func:`reach.engine.proofs.verified_step.verify_cell`; its sets and successors are sound
because U is proven by the checker over γ × latents before the reach step uses it.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

from checker.options import VerifyOptions
from checker.batch import checker_executor
from reach.base.cells import CellRecord
from reach.base.options import pass_hash_of
from reach.engine.proofs.verified_step import VerifyPassOptions, verify_cell
from reach.engine.reach_step.reachability import ReachOptions
from reach.graph.time_property import step_time_boxes
from reach.runner import Job, NetworkFile, run_job
from reach.systems.registry import build_system
from reach.systems.inputs import load_controller

__all__ = ["pass_hash", "run_checker_cells"]


def pass_hash(meta: dict, verify_options: VerifyOptions, options: VerifyPassOptions) -> str:
    """Hash of everything a cell's verified fields depend on."""
    vo = {k: getattr(verify_options, k) for k in VerifyOptions.help_texts()}
    return pass_hash_of([meta.get("options_hash"), meta.get("network_sha256"), vo,
                         options.to_dict()])


@dataclass(frozen=True)
class _Spec:
    """What a worker needs to verify cells of a run (travels with the job)."""

    system: str
    grid_shape: tuple[int, ...]
    network: NetworkFile
    verify_options: VerifyOptions
    options: VerifyPassOptions
    reach_options: ReachOptions
    digest: str


def _setup(spec: _Spec, threads: int) -> tuple:
    """Per worker process: system, network (the checker keeps to one thread: shared machine)."""
    system = build_system(spec.system, spec.grid_shape)
    return system, load_controller(spec.network.local_path(), system), spec


def _work(context: tuple, items: Sequence[tuple[int, dict]]) -> list[CellRecord]:
    """Cells (k, stored model): the verified fields of each (and, for a system with a
    time-window property, the sets of a new reach step per sub-interval)."""
    system, network, spec = context
    out = []
    for k, model in items:
        r = verify_cell(system, network, k, model, spec.verify_options, spec.reach_options,
                        spec.options)
        r.time_boxes = step_time_boxes(system.time_property, r.reach, system.step_s)
        out.append(CellRecord(r.k, {**r.fields(spec.digest), "verified_method": "checker"}))
    return out


def run_checker_cells(meta: dict, items: list[tuple[int, dict]], verify_options: VerifyOptions,
                      options: VerifyPassOptions, write: Callable[[list[CellRecord]], None],
                      workers: int | None = 1, progress: bool = True,
                      scheduler: str | None = None) -> None:
    """The checker's re-bloat of the stored models ``items`` (cell, model) of the run with
    metadata ``meta``; each finished cell's record (this pass's fields, ``verified_hash`` =
    :func:`pass_hash`) is handed to ``write``, the caller's single writer (it holds the run's
    lock). :func:`verify_run` stores them as they are; ``reach certify``'s tightening stage
    keeps them beside the cell's other proof and picks one."""
    if not items:
        return
    digest = pass_hash(meta, verify_options, options)
    spec = _Spec(meta["system"], tuple(meta["grid"]), NetworkFile.read(meta["network"]),
                 verify_options, options, ReachOptions(**meta.get("reach_options", {})), digest)
    # one cell per task: a cell takes seconds to minutes of verifier time
    with checker_executor(workers, scheduler) as executor:
        run_job(Job("verify", spec, _setup, _work), [[item] for item in items], write,
                executor=executor, desc="verify", progress=progress)

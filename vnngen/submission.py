"""The repo's ready-to-submit VNN-COMP benchmark of the default network (make benchmark-folder).

``python -m vnngen.submission --out benchmarks/vnncomp_taxinet_default`` draws a seeded sample of
cells (default 96) of the paper's 128 × 128 TaxiNet grid, computes their models with the
continuous-time analysis (``reach run --cells ...`` on the shipped default network, into
``runs/submission``; resumable, a few minutes on 2 cores), and exports them in the skip form over
γ × latents (the sound domain). With ``--run RUN`` or ``--models FILE`` the sample is drawn from
the cells that source already has a model for, and nothing is computed. The folder stays small
(one network, one VNN-LIB file per cell) and is rebuilt whole (atomically replaced) each time;
96 cells x 300 s = 8 h of timeouts, so ``instances.csv`` (the seed's <= 6 h selection, 72
instances) depends on the seed that ``generate_properties.py SEED`` is given.
"""
from __future__ import annotations

import argparse
import shlex
import sys

import numpy as np

from checker.errors import InputError as CheckerInputError
from reach.errors import InputError as ReachInputError
from vnngen.check import check_benchmark
from vnngen.errors import InputError
from vnngen.layout import ExportOptions, ExportSummary, export_benchmark
from vnngen.models import Domain
from vnngen.network import Form
from vnngen.query import resolve_models, resolve_network, resolve_system

__all__ = ["build_submission", "compute_run", "main", "sample_cells"]

WORK_RUN = "runs/submission"


def sample_cells(available: list[int], n: int, seed: int) -> list[int]:
    """``n`` of the ``available`` cells (all if fewer), drawn with ``seed``, sorted."""
    if n < 1:
        raise InputError(f"--cells must be >= 1, got {n}", where="--cells", fix="e.g. --cells 48")
    avail = sorted(available)
    if len(avail) <= n:
        return avail
    pick = np.random.default_rng(seed).choice(len(avail), size=n, replace=False)
    return sorted(avail[int(i)] for i in pick)


def compute_run(work: str, n_cells: int, seed: int, network: str | None,
                progress: bool = True) -> list[int]:
    """Run the reach analysis on a seeded sample of the 128 x 128 grid's cells; those cells."""
    from reach.cli import main as reach_main
    cells = sample_cells(list(range(resolve_system("taxinet").grid.n_cells)), n_cells, seed)
    argv = ["run", "--out", work, "--cells", ",".join(str(k) for k in cells), "--grid",
            "128x128", "--network", resolve_network(network)]
    rc = reach_main(argv + ([] if progress else ["--no-progress"]))
    if rc != 0:
        raise InputError(f"`reach {' '.join(argv)}` failed with exit {rc}", file=work,
                         fix="see the message above; the run resumes when started again")
    return cells


def build_submission(out: str, *, run: str | None = None, models: str | None = None,
                     network: str | None = None, n_cells: int = 96, seed: int = 0,
                     timeout_s: float = 300.0, command: str = "", work: str = WORK_RUN,
                     progress: bool = True) -> ExportSummary:
    """Export the sampled cells into ``out`` (replacing it) and check the result."""
    computed = None
    if run is None and models is None:
        computed = compute_run(work, n_cells, seed, network, progress)
        run = work
    system = resolve_system("taxinet", None, run)
    mset = resolve_models(system, models, run)
    # a computed sample is exported exactly (the work run may hold older cells too)
    cells = computed if computed is not None else sample_cells(list(mset.models), n_cells, seed)
    net = resolve_network(network, mset)
    opts = ExportOptions(form=Form.SKIP, domain=Domain.GAMMA, timeout_s=timeout_s, seed=seed)
    prov = {"command": command or "python -m vnngen.submission",
            "models_source": f"{mset.source} ({len(cells)} of {len(mset.models)} cells, "
                             f"seed {seed})"}
    summary = export_benchmark(mset.select(cells), system, net, out, opts, provenance=prov,
                               force=True)
    rep = check_benchmark(summary.out_dir)
    if not rep.ok:
        raise InputError(f"the built folder fails its check: {rep.problems[0]}", file=out,
                         fix="report this; the exporter wrote an invalid folder")
    return summary


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``python -m vnngen.submission --out DIR``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(prog="python -m vnngen.submission",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--out", required=True, metavar="DIR", help="folder to (re)build")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--run", metavar="RUN", help="sample from this reach run's cells "
                     "(default: compute a fresh sample)")
    src.add_argument("--models", metavar="FILE", help="sample from this cell models JSON")
    p.add_argument("--work", default=WORK_RUN, metavar="RUN",
                   help=f"run folder of the computed sample (default {WORK_RUN})")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")
    p.add_argument("--network", metavar="PATH", help="controller ONNX (default: the run's, "
                   "else the shipped default network)")
    p.add_argument("--cells", type=int, default=96, help="how many cells to sample (default 96)")
    p.add_argument("--seed", type=int, default=0, help="seed of the sample and the selection")
    p.add_argument("--timeout", type=float, default=300.0, help="per-instance timeout, s")
    a = p.parse_args(argv)
    try:
        s = build_submission(a.out, run=a.run, models=a.models, network=a.network,
                             n_cells=a.cells, seed=a.seed, timeout_s=a.timeout,
                             work=a.work, progress=not a.no_progress,
                             command="python -m vnngen.submission " +
                                     " ".join(shlex.quote(x) for x in argv))
    except (InputError, ReachInputError, CheckerInputError) as exc:
        print(f"vnngen.submission: error: {exc.one_line()}", file=sys.stderr)
        return 2
    print(f"{s.out_dir}: {s.n_instances} instances, {s.n_selected} in instances.csv "
          f"({s.selected_timeout_s:g} s), {s.bytes_on_disk / 1e6:.1f} MB; checked")
    return 0


if __name__ == "__main__":
    sys.exit(main())

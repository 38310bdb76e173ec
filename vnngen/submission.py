"""The ready-to-submit VNN-COMP benchmark of a controller (``make benchmark-folder``).

``python -m vnngen.submission --out DIR`` writes DIR in the competition's conventions:

    DIR/generate_properties.py  SEED -> 1.0/ and 2.0/ (numpy + onnx only; ``vnngen._portable``
                                inlined), drawing cells and perturbed regions from the seed
    DIR/benchmark.json          the calibrated cells the generator draws from
    DIR/network/NET.onnx        the controller (copied only into folders outside the repo when
                                its licence is not the project's; see --network-license)
    DIR/LICENSE, DIR/README.md  licence, origin, expected verdict mix, the checker's table
    DIR/1.0/, DIR/2.0/          the seed's instances (VNN-LIB 1.0 / 2.0 twins), instances.csv
                                without header; 1.0/counterexamples/ for the sat ones

Calibration (``--calibrate``, or when DIR has no benchmark.json; minutes of checker time): for
each of ``--cells`` sampled cells, (a) the built-in checker runs the cell's sampled U over gamma
x latents; a sat answer's counterexample (confirmed with onnxruntime by the checker) becomes the
cell's *witness*; (b) it tries to prove the sampled U over the cell box widened towards gamma by
t = 0.25, then t = 0 (the cell itself); the first unsat region is the cell's *proven box*.
Without --calibrate an existing benchmark.json is reused, so a rebuild only redraws seed 0 and
reruns the checker for the README's table of verdicts and times.

Both checker steps fan out on the run layer (``--workers N`` or ``--scheduler ADDRESS|local:N``;
default this process): the calibration one cell per task (:mod:`vnngen.calibration`), the table
one instance per task (``checker batch``'s job, :mod:`checker.batch`), each in the cells' or the
csv's order whatever finished first.
"""
from __future__ import annotations

import argparse
import inspect
import json
import os
import shutil
import subprocess
import sys
import time

import numpy as np

from checker.cli_args import OneLineParser, add_executor_flags
from checker.cli_boundary import run_cli
from checker.io.digest import file_sha256
from vnngen import _portable
from vnngen import _submission_generator as generator
from vnngen.calibration import EXPANSIONS, calibrate
from checker.errors import InputError
from vnngen.query import resolve_models, resolve_network, resolve_system
from vnngen.submission_text import MIT_LICENSE, counterexample_text, readme

__all__ = ["sample_cells", "write_generator", "calibrate", "build_submission", "main"]

def sample_cells(available: list[int], n: int, seed: int) -> list[int]:
    """``n`` of the ``available`` cells (all if fewer), drawn with ``seed``, sorted."""
    if n < 1:
        raise InputError(f"--cells must be >= 1, got {n}", where="--cells", fix="e.g. --cells 12")
    avail = sorted(available)
    if len(avail) <= n:
        return avail
    pick = np.random.default_rng(seed).choice(len(avail), size=n, replace=False)
    return sorted(avail[int(i)] for i in pick)


def write_generator(folder: str) -> str:
    """DIR/generate_properties.py: ``_portable`` inlined above the generator (one file, so the
    folder needs nothing but numpy and onnx)."""
    port = inspect.getsource(_portable)
    gen = inspect.getsource(generator)
    gen_lines = [ln for ln in gen.splitlines()
                 if "# inline-skip" not in ln and not ln.startswith("from __future__")
                 and not ln.startswith("#!")]
    port_lines = [ln for ln in port.splitlines()
                  if not ln.startswith("#!") and not ln.startswith("from __future__")]
    text = "\n".join(["#!/usr/bin/env python3", *gen_lines[:_doc_end(gen_lines)],
                      "from __future__ import annotations", "",
                      "# ---- vnngen/_portable.py (inlined) " + "-" * 60,
                      *port_lines, "", "# ---- vnngen/_submission_generator.py " + "-" * 56,
                      *gen_lines[_doc_end(gen_lines):]]) + "\n"
    path = os.path.join(folder, "generate_properties.py")
    with open(path + ".tmp", "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(path + ".tmp", path)
    return path


def _doc_end(lines: list[str]) -> int:
    """Index just past the module docstring of ``lines``."""
    quotes = [i for i, ln in enumerate(lines) if '"""' in ln]
    return quotes[1] + 1 if len(quotes) > 1 and quotes[0] <= 1 else 0


def run_generator(folder: str, seed: int) -> None:
    """``python generate_properties.py SEED`` in the folder, as the organisers run it."""
    proc = subprocess.run([sys.executable, "generate_properties.py", str(seed)], cwd=folder,
                          capture_output=True, text=True, env={"PATH": os.environ.get("PATH", "")})
    if proc.returncode != 0:
        raise InputError("generate_properties.py failed: "
                         + (proc.stderr.strip().splitlines() or ["?"])[-1], file=folder,
                         fix="recalibrate with --calibrate")


def _check_counterexample(prop: str, x, y, y_engine, tol: float = 1e-4) -> None:
    """The scoring script's two tests on a counterexample: onnxruntime's Y (written to the file)
    is within tol of the engine's, and (X, Y) violates the property within tol."""
    from checker.io.vnnlib import read_vnnlib
    spec = read_vnnlib(prop)
    x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
    ok = float(np.max(np.abs(y - np.asarray(y_engine, dtype=float)))) < tol and any(
        np.all(x >= q.input_box[:, 0] - tol) and np.all(x <= q.input_box[:, 1] + tol)
        and any(np.all(d.a_x @ x + d.a_y @ y <= d.b + tol) for d in q.disjuncts)
        for q in spec.queries)
    if not ok:
        from checker.errors import SoundnessViolation
        raise SoundnessViolation(f"{prop}: the checker's counterexample fails the scoring checks")


def table(folder: str, seed: int, *, workers: int | None = 1,
          scheduler: str | None = None) -> list[dict]:
    """Run the checker on every 1.0/ instance of ``seed``; write the sat counterexamples.

    The instances run on the run layer (``checker batch``'s job: a local pool or Dask), and
    come back in the csv's order; each counterexample is checked here as the scoring script
    does before it is written."""
    from checker.batch import BatchItem, run_batch
    from checker.instance import read_instances
    from checker.options import VerifyOptions
    from vnngen.network import read_onnx, run_onnx
    with open(os.path.join(folder, "benchmark.json"), encoding="utf-8") as fh:
        config = json.load(fh)
    insts = generator.draw(config, seed)
    base = os.path.join(folder, "1.0")
    cex_dir = os.path.join(base, "counterexamples")
    shutil.rmtree(cex_dir, ignore_errors=True)
    os.makedirs(cex_dir)
    listed = read_instances(os.path.join(base, "instances.csv"))
    items = [BatchItem(k, r.line, r.onnx, r.vnnlib, VerifyOptions(timeout_s=r.timeout_s))
             for k, r in enumerate(listed, start=1)]
    rows = []

    def emit(rec: dict) -> None:
        inst, listed_row = insts[rec["index"] - 1], listed[rec["index"] - 1]
        if rec["result"] == "error":
            raise InputError(rec["error"], file=os.path.join(base, "instances.csv"),
                             where=str(listed_row.line), fix="recalibrate with --calibrate")
        onnx_rel, prop_rel = (os.path.relpath(p, base) for p in (listed_row.onnx,
                                                                 listed_row.vnnlib))
        cex = rec["counterexample"]
        if cex is not None:
            y = run_onnx(read_onnx(listed_row.onnx), np.asarray([cex["X"]]))[0]
            _check_counterexample(listed_row.vnnlib, cex["X"], y, cex["Y"])
            stem = f"{os.path.basename(onnx_rel)[:-5]}_{os.path.basename(prop_rel)[:-7]}"
            with open(os.path.join(cex_dir, stem + ".counterexample"), "w",
                      encoding="utf-8") as fh:
                fh.write(counterexample_text(cex["X"], y))
        rows.append({"vnnlib": prop_rel, "expected": inst["kind"], "verdict": rec["result"],
                     "seconds": rec["seconds"], "tier": inst.get("tier")})
        print(f"{prop_rel}: expected {inst['kind']}, checker {rec['result']} "
              f"({rec['seconds']:.2f} s)", flush=True)

    run_batch(items, emit, workers=workers, scheduler=scheduler, no_cache=True)
    return rows


def _adopt_config(config_file: str, network: str | None, out: str) -> None:
    """Use a committed calibration: copy it and its network (sha256 checked) into ``out``."""
    try:
        with open(config_file, encoding="utf-8") as fh:
            config = json.load(fh)
    except (OSError, ValueError, RecursionError) as exc:
        raise InputError(f"cannot read the calibration ({type(exc).__name__})", file=config_file,
                         fix="pass the benchmark.json written by --calibrate") from None
    if not isinstance(config, dict) or not {"network", "network_sha256", "cells"} <= set(config):
        raise InputError("not a calibration (needs network, network_sha256, cells)",
                         file=config_file, fix="pass the benchmark.json written by --calibrate")
    net = network or os.path.join(os.path.dirname(config_file), config["network"])
    if not os.path.isfile(net) or file_sha256(net) != config["network_sha256"]:
        raise InputError("the network is missing or is not the calibrated one (sha256)",
                         file=net, fix="pass --network with the file the calibration names")
    os.makedirs(os.path.join(out, "network"), exist_ok=True)
    dst = os.path.join(out, config["network"])
    if os.path.abspath(net) != os.path.abspath(dst):
        shutil.copyfile(net, dst)
    if os.path.abspath(config_file) != os.path.abspath(os.path.join(out, "benchmark.json")):
        shutil.copyfile(config_file, os.path.join(out, "benchmark.json"))


def build_submission(out: str, *, models: str | None = None, run: str | None = None,
                     network: str | None = None, n_cells: int = 12, seed: int = 0,
                     n_sat: int = 8, n_unsat: int = 16, timeout_s: float = 120.0,
                     calibrate_cells: bool = False, probe_s: float = 20.0, proof_s: float = 60.0,
                     name: str = "taxinet_default", origin: str = "", license_file: str = "",
                     license_note: str = "", command: str = "", with_table: bool = True,
                     config_file: str = "", workers: int | None = 1,
                     scheduler: str | None = None, system: str = "taxinet") -> dict:
    """Write (or refresh) the submission folder; returns a summary. ``system`` names the closed
    loop of a models file (a run records its own); its controller may have m outputs (each
    cell's model then has one row per output, and each instance 2m disjuncts)."""
    t0 = time.perf_counter()
    if os.path.exists(out) and not os.path.isdir(out):
        raise InputError("is a file, not a folder", file=out, where="--out",
                         fix="give a folder to write or refresh (it is made if missing)")
    cfg_path = os.path.join(out, "benchmark.json")
    if config_file and not calibrate_cells:
        _adopt_config(config_file, network, out)
    elif calibrate_cells or not os.path.isfile(cfg_path):
        sysm = resolve_system(system, None, run)
        mset = resolve_models(sysm, models, run)
        net = resolve_network(network, mset)
        from vnngen.models import require_outputs
        from vnngen.network import inspect_graph, read_onnx
        shape = inspect_graph(read_onnx(net), sysm.contract.n_inputs, net)
        require_outputs(mset.n_outputs, shape.n_outputs, mset.source, net)
        cells = sample_cells(list(mset.models), n_cells, seed)
        os.makedirs(os.path.join(out, "network"), exist_ok=True)
        rel = f"network/{os.path.basename(net)}"
        shutil.copyfile(net, os.path.join(out, rel))
        c = sysm.contract
        config = {"name": name, "network": rel, "network_sha256": file_sha256(net),
                  "system": sysm.name, "n_outputs": mset.n_outputs,
                  "latent_low": list(c.latent_low), "latent_high": list(c.latent_high),
                  "state_scale": list(c.state_scale), "n_sat": n_sat, "n_unsat": n_unsat,
                  "timeout_s": timeout_s, "models_source": mset.source,
                  "origin": origin, "license_note": license_note, "license_file": license_file,
                  "calibration": {"probe_s": probe_s, "proof_s": proof_s,
                                  "expansions": list(EXPANSIONS)},
                  "cells": calibrate(mset.select(cells), net, c, probe_s, proof_s,
                                     workers=workers, scheduler=scheduler)}
        with open(cfg_path + ".tmp", "w", encoding="utf-8") as fh:
            json.dump(config, fh, indent=1)
        os.replace(cfg_path + ".tmp", cfg_path)
    with open(cfg_path, encoding="utf-8") as fh:
        config = json.load(fh)
    write_generator(out)
    license_file = license_file or config.get("license_file") or ""
    with open(os.path.join(out, "LICENSE"), "w", encoding="utf-8") as fh:
        if license_file:
            with open(license_file, encoding="utf-8") as src:
                fh.write(src.read())
        else:
            fh.write(MIT_LICENSE)
    run_generator(out, seed)
    rows = table(out, seed, workers=workers, scheduler=scheduler) if with_table else []
    origin = origin or config.get("origin") or ("the project's default TaxiNet controller "
                                                "(`reach/default_net`, trained by "
                                                "`make retrain-default-net`)")
    license_note = license_note or config.get("license_note") or "MIT, the project's licence"
    command = command or "python -m vnngen.submission"
    if config.get("instances") is not None:
        from vnngen.tiers_text import tiered_readme, write_plot
        if with_table:
            write_plot(out, config, rows)
        text = tiered_readme(config, rows, origin, license_note, command)
    else:
        text = readme(config, rows, origin, license_note, command)
    with open(os.path.join(out, "README.md") + ".tmp", "w", encoding="utf-8") as fh:
        fh.write(text)
    os.replace(os.path.join(out, "README.md") + ".tmp", os.path.join(out, "README.md"))
    from vnngen.check import check_benchmark
    for v in generator.VERSIONS:
        rep = check_benchmark(os.path.join(out, v), require_portable=True)
        if not rep.ok:
            raise InputError(f"the built {v}/ fails its check: {rep.problems[0]}", file=out,
                             fix="report this; the generator wrote an invalid folder")
    return {"out": out, "rows": rows, "seconds": time.perf_counter() - t0}


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``python -m vnngen.submission --out DIR``."""
    argv = list(sys.argv[1:] if argv is None else argv)
    p = OneLineParser(prog="python -m vnngen.submission",
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                description=__doc__.split("\n\n")[0], epilog=_EPILOG)
    p.add_argument("--out", required=True, metavar="DIR", help="folder to write or refresh")
    src = p.add_mutually_exclusive_group()
    src.add_argument("--run", metavar="RUN", help="calibrate from this reach run's cells")
    src.add_argument("--models", metavar="FILE", help="calibrate from this cell models JSON")
    p.add_argument("--network", metavar="PATH", help="controller ONNX (default: the run's, "
                   "else the shipped default network)")
    p.add_argument("--system", default="taxinet", help="closed loop of a --models file (a run "
                   "records its own; default taxinet)")
    p.add_argument("--calibrate", action="store_true", help="recompute benchmark.json")
    p.add_argument("--config", metavar="FILE", default="",
                   help="reuse this committed calibration (benchmark.json) and --network")
    p.add_argument("--cells", type=int, default=12, help="cells to calibrate (default 12)")
    p.add_argument("--seed", type=int, default=0, help="seed of the cell sample and the draw")
    p.add_argument("--sat", type=int, default=8, help="sat instances per seed (default 8)")
    p.add_argument("--unsat", type=int, default=16, help="unsat instances per seed (default 16)")
    p.add_argument("--timeout", type=float, default=120.0, help="per-instance timeout, s")
    p.add_argument("--name", default="taxinet_default", help="benchmark name (file stems)")
    p.add_argument("--origin", default="", help="README: where the network comes from")
    p.add_argument("--license-file", default="", help="LICENSE to ship (default: MIT, ours)")
    p.add_argument("--license-note", default="", help="README: the network's licence")
    p.add_argument("--no-table", action="store_true", help="skip the checker table")
    add_executor_flags(p, workers_default="1, this process", unit="calibration probes and "
                       "the checker table", store="the folder")
    a = p.parse_args(argv)
    cmd = "python -m vnngen.submission " + " ".join(argv)
    return run_cli("vnngen.submission", lambda: _build_and_report(a, cmd))


def _build_and_report(a: argparse.Namespace, cmd: str) -> int:
    """Build the folder the flags ``a`` ask for and print its checker table's line."""
    from checker.runner import check_workers
    check_workers(a.workers)
    s = build_submission(a.out, models=a.models, run=a.run, network=a.network,
                         n_cells=a.cells, seed=a.seed, n_sat=a.sat, n_unsat=a.unsat,
                         timeout_s=a.timeout, calibrate_cells=a.calibrate, name=a.name,
                         origin=a.origin, license_file=a.license_file,
                         license_note=a.license_note, command=cmd,
                         with_table=not a.no_table, config_file=a.config,
                         workers=a.workers or 1, scheduler=a.scheduler, system=a.system)
    rows = s["rows"]
    ok = sum(r["verdict"] == r["expected"] for r in rows)
    solved = sum(r["verdict"] in ("sat", "unsat") for r in rows)
    secs = sorted(r["seconds"] for r in rows)
    median = f", median {secs[len(secs) // 2]:.1f} s" if secs else ""
    print(f"{s['out']}: {len(rows)} instances checked, {ok} as expected, {solved} solved"
          f"{median}, {s['seconds']:.0f} s; 1.0/ and 2.0/ pass `vnngen check --portable`")
    return 0


_EPILOG = """examples:
  python -m vnngen.submission --out benchmarks/vnncomp_taxinet_default       # make benchmark-folder
  python -m vnngen.submission --out build/vnncomp_taxinet_paper \\
      --config benchmarks/vnncomp_taxinet_paper/benchmark.json \\
      --network ../shared/taxinet/AllInOne.onnx --name taxinet_paper \\
      --license-file ../shared/taxinet/LICENSE --license-note MIT   # make benchmark-folder-paper
  python -m vnngen.submission --out build/vnncomp_taxinet_paper --calibrate \\
      --models ../shared/taxinet/paper_cells.json --network ../shared/taxinet/AllInOne.onnx \\
      --name taxinet_paper --license-file ../shared/taxinet/LICENSE --license-note MIT
"""


if __name__ == "__main__":
    sys.exit(main())

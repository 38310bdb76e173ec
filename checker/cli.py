"""`checker`: decide VNN-COMP instances (ONNX network + VNN-LIB property) from the shell.

Commands (`checker COMMAND --help` explains each):

    checker verify MODEL.onnx PROP.vnnlib [--timeout S] [--json] [--device cpu|cuda]
    checker verify cell_123 --bench DIR     the cell's instance in a vnngen benchmark folder
    checker verify cell_123 --run RUN       the cell's query built in memory from a reach run
    checker batch instances.csv [--json] [--workers N | --scheduler ADDRESS|local:N]
                               [--results FILE.jsonl]    a whole benchmark, resumable
    checker verify QUERY.vnnlib --network N=FILE.onnx [--network M=G.onnx ...] [--timeout S]
                                            a VNN-LIB 2.0 query, as the 2.0 standard's solver
                                            interface (sat is followed by the assignment)
    checker supports --onnx-operators       what the checker handles (see `supports --help`)

Verdict words: sat (a counterexample exists and onnxruntime on the original file confirmed
it), unsat (proved), timeout (timed-out in the 2.0 form), unknown. Exit status 0 for every
verdict; 2 for bad input (one line on stderr: file, place, fix; no traceback), 130 when
interrupted: the one boundary of every program (checker.cli_boundary.run_cli). Anything
else is a bug and keeps its traceback.

Start-up is kept cheap (one process per instance in VNN-COMP): this module imports only the
standard library, the options dataclass and the capability table; the parser, the engine and
onnx load on first use.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import MISSING, fields

from checker.capabilities import CAPABILITIES
from checker.cli_args import OneLineParser, PrintAction, add_executor_flags
from checker.cli_boundary import run_cli
from checker.errors import InputError
from checker.options import VerifyOptions

__all__ = ["main"]

_EXPLICIT = {"timeout_s", "device"}          # options with their own documented flags


def _add_engine_flags(p: argparse.ArgumentParser, timeout_help: str) -> None:
    """--timeout, --device and one flag per other VerifyOptions field (help from its metadata)."""
    p.add_argument("--timeout", type=float, metavar="S", help=timeout_help)
    p.add_argument("--device", choices=["cpu", "cuda"], help="where bounds are computed "
                   "(default cpu; cuda needs a GPU)")
    p.add_argument("--json", action="store_true", help="machine-readable output (see above)")
    p.add_argument("--no-cache", action="store_true", help="convert the ONNX file even if a "
                   "converted copy is cached (the cache is keyed by the file's SHA-256)")
    p.add_argument("--config", metavar="FILE", help="engine options from a .toml or .json file "
                   "(keys = the option names below with '_', e.g. timeout_s = 60); flags win")
    g = p.add_argument_group("engine options (defaults in parentheses)")
    helps = VerifyOptions.help_texts()
    for f in fields(VerifyOptions):
        if f.name in _EXPLICIT or f.default is MISSING:
            continue
        g.add_argument("--" + f.name.replace("_", "-"), type=type(f.default), dest=f.name,
                       metavar=type(f.default).__name__.upper(),
                       help=f"{helps[f.name]} ({f.default})")


def _parser() -> argparse.ArgumentParser:
    """The argparse tree: verify and batch, engine flags generated from VerifyOptions."""
    top = OneLineParser(
        prog="checker", description=__doc__.split("\n\nStart-up")[0],
        epilog="Example: checker verify net.onnx prop.vnnlib --timeout 60 --json",
        formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = top.add_subparsers(dest="command", required=True, metavar="COMMAND")
    v = sub.add_parser(
        "verify", help="decide one instance", formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Decide one instance. Prints sat, unsat, timeout or unknown; with --json one "
        'object {"result", "seconds", "counterexample": {"X": [...], "Y": [...]} | null} '
        "(seconds: reading + verifying).",
        epilog="examples:\n  checker verify net.onnx prop.vnnlib --timeout 60\n"
        "  checker verify query.vnnlib --network f=f.onnx --network g=g.onnx --timeout 60\n"
        "  checker verify cell_1290 --bench bench_all --json   (a `vnngen export` folder)\n"
        "  checker verify cell_10_10 --run runs/default\n"
        "  checker verify cell_10_10 --run runs/default --rebloat --json   (U_j per output)")
    v.add_argument("target", nargs="+", metavar="MODEL.onnx PROP.vnnlib | CELL | QUERY.vnnlib",
                   help="a network and a property (.gz accepted), or a cell id "
                   "(cell_<k> or cell_<i>_<j>) with --bench or --run, or a VNN-LIB 2.0 query "
                   "with --network")
    v.add_argument("--network", action="append", metavar="NAME=FILE.onnx",
                   help="VNN-LIB 2.0: the ONNX file of the query's network NAME, once per "
                   "network not marked equal-to; prints sat (then NAME TYPE [dims] and the "
                   "values of each tensor), unsat, unknown or timed-out")
    src = v.add_mutually_exclusive_group()
    src.add_argument("--bench", metavar="DIR", help="vnngen benchmark folder holding the cell "
                     "(DIR/pool.csv or DIR/instances.csv, DIR/vnnlib/cell_<k>.vnnlib)")
    src.add_argument("--run", metavar="RUN", help="reach run folder: the cell's conformance "
                     "query is built in memory (vnngen, io form)")
    v.add_argument("--rebloat", action="store_true", help="with --run: re-bloat each network "
                   "output's U_j of the cell (x1.1 after each onnxruntime-confirmed "
                   "counterexample) until it is proved, and print the U_j proved per output "
                   "(nothing is written; `reach verify` stores them); --timeout is per query")
    v.add_argument("-v", "--verbose", action="store_true", help="engine statistics on stderr")
    _add_engine_flags(v, "wall-clock budget in seconds (default: the benchmark's timeout with "
                      f"--bench, else {VerifyOptions().timeout_s:g})")
    v.set_defaults(func=_cmd_verify)
    b = sub.add_parser(
        "batch", help="decide every instance of an instances.csv (local pool or Dask)",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        description="Decide every row 'onnx,vnnlib,timeout' of a VNN-COMP instances.csv (paths "
        "relative to the csv's folder): one line per instance in the csv's order, then a "
        "summary. With --json: one JSON object per instance, then {\"summary\": {...}}. A row "
        "with bad input prints 'error' and the run goes on; the exit status is then 2. By "
        "default in this process; --workers N or --scheduler spread the rows over processes or "
        "a Dask cluster (the verdicts do not depend on it; the instances then share the cores, "
        "so the timeouts buy less work each). --results FILE keeps every finished row; a rerun "
        "with the same files and options takes those from it (a killed batch resumes).",
        epilog="examples:\n  checker batch ../shared/vnncomp2024/linearizenn/instances.csv\n"
        "  checker batch bench/instances.csv --workers 2 --results bench-results.jsonl\n"
        "  checker batch bench/instances.csv --scheduler tcp://head:8786 --json")
    b.add_argument("csv", metavar="instances.csv")
    add_executor_flags(b, workers_default="1, this process", unit="instances",
                       store="the results file")
    b.add_argument("--results", metavar="FILE.jsonl", help="keep each finished instance in "
                   "FILE (JSON lines, rewritten atomically after each); a rerun with the same "
                   "files and options decides only the instances not in it; rows of other "
                   "work (another csv, other options) are kept in it; one batch at a time "
                   "per FILE")
    _add_engine_flags(b, "per-instance budget in seconds (default: the csv's timeout column)")
    b.set_defaults(func=_cmd_batch)
    c = sub.add_parser("supports", help="what the checker handles (VNN-LIB 2.0 capabilities)",
                       description="Answer one capability question of the VNN-LIB 2.0 "
                       "standard's solver interface, one item per line on stdout.")
    g = c.add_mutually_exclusive_group(required=True)
    for flag, (text, _) in CAPABILITIES.items():
        g.add_argument("--" + flag, dest="capability", action="store_const", const=flag,
                       help=text)
    c.set_defaults(func=_cmd_supports)
    top.add_argument("--name", action=PrintAction, text=lambda: "nncs-conformance checker",
                     help="print the solver's name")
    top.add_argument("--version", action=PrintAction, text=_version,
                     help="print the solver's version")
    return top


def _version() -> str:
    from importlib.metadata import PackageNotFoundError, version
    try:
        return version("nncs-conformance")
    except PackageNotFoundError:       # run from a source tree that was never installed
        return "unknown (not installed)"


def _one_blas_thread() -> None:
    """One BLAS thread unless the environment says otherwise, set before numpy loads: the
    verifier's many small products run 2-6x slower with a thread per core (ACAS Xu 1_5 property
    2: 116 s against 34 s on 2 cores, where the threads spin on each product). In a process
    that has loaded numpy already (a caller's), nothing is changed."""
    if "numpy" not in sys.modules:
        for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
            os.environ.setdefault(var, "1")


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``checker`` console script; returns the exit status."""
    _one_blas_thread()
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:              # argparse: --help (0) or a usage error (2)
        return int(exc.code or 0)
    return run_cli("checker", lambda: args.func(args))



# --------------------------------------------------------------------------------------------


def _config(path: str) -> dict:
    """Engine options from a TOML or JSON file; unknown keys are an InputError."""
    try:
        if path.endswith(".toml"):
            import tomllib
            with open(path, "rb") as fh:
                d = tomllib.load(fh)
        else:
            with open(path, encoding="utf-8") as fh:
                d = json.load(fh)
    except (OSError, ValueError, RecursionError) as exc:   # json/tomllib: ValueError; nested
                                                           # 1e5 deep: RecursionError
        raise InputError(f"cannot read the options file ({exc})", file=path,
                         fix="give a .toml or .json file of option = value pairs") from None
    names = {f.name for f in fields(VerifyOptions)}
    if not isinstance(d, dict) or set(d) - names:
        bad = sorted(set(d) - names) if isinstance(d, dict) else d
        raise InputError(f"unknown option(s) {bad}", file=path,
                         fix="valid keys: " + ", ".join(sorted(names)))
    return d


def _options(args: argparse.Namespace, timeout_s: float | None) -> VerifyOptions:
    """VerifyOptions from --config, then the flags given (the dataclass validates values)."""
    d = _config(args.config) if args.config else {}
    if timeout_s is not None:
        d.setdefault("timeout_s", timeout_s)
    d.update({f.name: getattr(args, f.name) for f in fields(VerifyOptions)
              if f.name not in _EXPLICIT and getattr(args, f.name, None) is not None})
    if args.device:
        d["device"] = args.device
    if args.timeout is not None:
        d["timeout_s"] = args.timeout
    try:
        return VerifyOptions(**d)
    except InputError as exc:
        name = (exc.where or "").split(".")[-1]
        flag = "--timeout" if name == "timeout_s" else "--" + name.replace("_", "-")
        raise InputError(exc.message, file=args.config, where=flag, fix=exc.fix) from None


def _loader(args: argparse.Namespace):
    """ONNX path -> Network, through the converted-network cache unless --no-cache."""
    if args.no_cache:
        from checker.io.onnx_graph import load_network
        return load_network
    from checker.io.network_cache import load_network_cached
    return load_network_cached


def _cmd_verify(args: argparse.Namespace) -> int:
    """`checker verify`: one instance (files, a benchmark's cell, or a run's cell)."""
    from checker.instance import run_instance
    if args.network or (len(args.target) == 1 and not (args.bench or args.run)
                        and args.target[0].endswith((".vnnlib", ".vnnlib.gz"))):
        return _cmd_verify_query(args)
    if args.rebloat:
        return _cmd_rebloat(args)
    t0 = time.perf_counter()
    spec = None
    if args.bench or args.run:
        if len(args.target) != 1:
            raise InputError(f"with --{'bench' if args.bench else 'run'} give one cell id, got "
                             f"{len(args.target)} arguments", where="verify",
                             fix="checker verify cell_123 --bench DIR")
        if args.bench:
            from checker.cells import bench_instance
            onnx_path, vnnlib_path, timeout = bench_instance(args.bench, args.target[0])
        else:
            from checker.cells import run_query
            spec, onnx_path, vnnlib_path = run_query(args.run, args.target[0])
            timeout = None
    else:
        if len(args.target) != 2:
            raise InputError(f"expected MODEL.onnx PROP.vnnlib, got {len(args.target)} "
                             "argument(s)", where="verify",
                             fix="checker verify net.onnx prop.vnnlib, or a cell id with --bench")
        onnx_path, vnnlib_path = args.target
        timeout = None
    out = run_instance(onnx_path, vnnlib_path, _options(args, timeout), load=_loader(args),
                       spec=spec)
    out.seconds = time.perf_counter() - t0
    if args.json:
        print(json.dumps(out.as_json()))
    else:
        print(out.result)
    if args.verbose:
        print(json.dumps(out.stats, default=str), file=sys.stderr)
    return 0


def _cmd_rebloat(args: argparse.Namespace) -> int:
    """`checker verify cell_K --run RUN --rebloat`: the U_j proved per output of one cell."""
    if not args.run or len(args.target) != 1:
        raise InputError("--rebloat takes one cell id and --run RUN", where="--rebloat",
                         fix="checker verify cell_123 --run RUN --rebloat")
    from checker.cells import run_rebloat
    rep = run_rebloat(args.run, args.target[0], _options(args, None))
    if args.json:
        print(json.dumps(rep))
        return 0
    for r in rep["outputs"]:
        end = (f"verified {r['verified_U']}" if r["verified"] else
               f"undecided ({r['history'][-1]['lower']} / {r['history'][-1]['upper']})")
        print(f"{rep['cell']} output {r['output']}: U {r['U']} -> {end}, {r['rounds']} round(s)")
    print("verified" if rep["verified"] else "undecided")
    return 0


def _cmd_verify_query(args: argparse.Namespace) -> int:
    """`checker verify QUERY --network N=FILE ...`: the VNN-LIB 2.0 solver interface."""
    from checker.solver_interface import parse_network_flags, verify_query
    if args.bench or args.run or len(args.target) != 1:
        raise InputError(f"--network takes one VNN-LIB 2.0 query, got {len(args.target)} "
                         "argument(s)" + (" and --bench/--run" if args.bench or args.run else ""),
                         where="verify", fix="checker verify query.vnnlib --network N=net.onnx")
    ans = verify_query(args.target[0], parse_network_flags(args.network or []),
                       _options(args, None), load=_loader(args))
    if ans.reason:
        print(f"checker: unknown: {ans.reason}", file=sys.stderr)
    print(json.dumps(ans.as_json()) if args.json else "\n".join([ans.result,
                                                                 *(ans.assignment or [])]))
    if args.verbose and ans.stats is not None:
        print(json.dumps(ans.stats, default=str), file=sys.stderr)
    return 0


def _cmd_supports(args: argparse.Namespace) -> int:
    """`checker supports --CAPABILITY`: one answer item per line."""
    from checker.capabilities import supports
    for line in supports(args.capability):
        print(line)
    return 0


def _cmd_batch(args: argparse.Namespace) -> int:
    """`checker batch`: every row of an instances.csv, one line each in csv order, a summary.
    The results file, if any, stays locked until the batch ends (one writer)."""
    import contextlib
    with contextlib.ExitStack() as stack:
        return _batch(args, stack)


def _batch(args: argparse.Namespace, stack) -> int:
    """The body of `checker batch` (``stack`` holds the results file's lock)."""
    from checker.batch import BatchItem, ResultsFile, row_key, run_batch
    from checker.instance import read_instances
    from checker.runner import check_workers
    t_wall = time.perf_counter()
    rows = read_instances(args.csv)
    _options(args, rows[0].timeout_s)          # bad flags fail once, before any instance
    check_workers(args.workers)
    folder = os.path.dirname(os.path.abspath(args.csv))
    names = {k: tuple(os.path.relpath(p, folder) for p in (inst.onnx, inst.vnnlib))
             for k, inst in enumerate(rows, start=1)}
    items = [BatchItem(k, inst.line, inst.onnx, inst.vnnlib, _options(args, inst.timeout_s))
             for k, inst in enumerate(rows, start=1)]
    results, stored, keys = None, {}, {}
    if args.results:
        digests: dict[str, str] = {}
        keys = {it.index: row_key(names[it.index], rows[it.index - 1], it.options, digests)
                for it in items}
        results = ResultsFile(args.results)
        stack.enter_context(results.lock())
        stored = results.load(keys)
    progress = not args.json and sys.stderr.isatty()
    counts = {k: 0 for k in ("sat", "unsat", "timeout", "unknown", "error")}
    seconds: list[float] = []
    width = len(str(len(rows)))

    def emit(rec: dict) -> None:
        k = rec["index"]
        if rec.get("error"):
            print(f"checker: error: {args.csv}:{rows[k - 1].line}: {rec['error']}",
                  file=sys.stderr)
        counts[rec["result"]] += 1
        seconds.append(float(rec["seconds"]))
        if args.json:
            line = json.dumps({"index": k, "onnx": names[k][0], "vnnlib": names[k][1],
                               "result": rec["result"], "seconds": rec["seconds"],
                               "counterexample": rec["counterexample"]})
        else:
            line = (f"[{k:{width}d}/{len(rows)}] {rec['result']:<8s} {rec['seconds']:8.2f} s  "
                    f"{names[k][0]}  {names[k][1]}")
        if progress:
            from tqdm import tqdm
            tqdm.write(line)
        else:
            print(line, flush=True)

    try:
        run_batch(items, emit, stored=stored, results=results,
                  extra=lambda r: {"onnx": names[r["index"]][0], "vnnlib": names[r["index"]][1],
                                   "key": keys[r["index"]]} if keys else {},
                  workers=args.workers or 1, scheduler=args.scheduler, progress=progress,
                  no_cache=args.no_cache)
    except KeyboardInterrupt:
        kept = f"; the finished ones are kept in {args.results}, run again to resume" \
            if args.results else ""
        print(f"checker: interrupted after {len(seconds)} of {len(rows)} instances{kept}",
              file=sys.stderr)
        return 130
    srt = sorted(seconds)
    median = (srt[(len(srt) - 1) // 2] + srt[len(srt) // 2]) / 2
    summary = {"instances": len(rows), **counts, "total_s": round(sum(seconds), 3),
               "median_s": round(median, 4), "wall_s": round(time.perf_counter() - t_wall, 3),
               "from_results_file": len(stored),
               "other_work_kept": results.kept_from_other_work if results is not None else 0}
    if args.json:
        print(json.dumps({"summary": summary}))
    else:
        print(f"{len(rows)} instances: " + ", ".join(f"{counts[k]} {k}" for k in counts) +
              f"; total {summary['total_s']:.2f} s, median {median:.2f} s, "
              f"wall {summary['wall_s']:.2f} s"
              + (f"; {len(stored)} taken from {args.results}" if stored else "")
              + (f"; {results.kept_from_other_work} row(s) of other work kept in it"
                 if results is not None and results.kept_from_other_work else ""))
    return 2 if counts["error"] else 0


if __name__ == "__main__":
    sys.exit(main())

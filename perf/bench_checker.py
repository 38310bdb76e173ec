"""Checker speed on the 60 linearizenn instances (VNN-COMP 2024), whole processes.

Three ways, all sequential, all on the same machine in the same call:

* ``run_instance.sh`` per instance after ``prepare_instance.sh`` (the competition's protocol:
  preparation is untimed; here it converts the network into the checker's cache);
* ``run_instance.sh`` per instance with an empty cache each time (no preparation at all);
* one ``checker batch instances.csv`` process for all 60.

Wall time per instance is measured around the whole script, peak memory is the maximum resident
set size of the child and its descendants (``os.wait4``). Every verdict is compared with
``expected_results.csv`` and every ``sat`` counterexample is re-run through onnxruntime here.
Target: <= 90 s in total through run_instance.sh on 2 cores.
"""
from __future__ import annotations

import csv
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
LINEARIZENN = ROOT.parent / "shared" / "vnncomp2024" / "linearizenn"
SCRIPTS = ROOT / "checker" / "vnncomp"


def _timed(cmd: list[str], env: dict, stdout=subprocess.DEVNULL) -> tuple[float, int, int, str]:
    """(wall s, max RSS KiB of the process tree, exit status, stderr) of one command."""
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, env=env, stdout=stdout, stderr=subprocess.PIPE)
    err = proc.stderr.read().decode(errors="replace")
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return time.perf_counter() - t0, int(usage.ru_maxrss), proc.returncode, err


def _expected() -> list[tuple[str, str, str]]:
    with open(LINEARIZENN / "expected_results.csv", newline="") as fh:
        return [(r["onnx"], r["vnnlib"], r["expected"]) for r in csv.DictReader(fh)]


def _parse_sat(text: str) -> tuple[list[float], list[float]]:
    """(X, Y) of a sat result file ((X_0 v) ... (Y_0 v) ...)."""
    vals = {}
    for tok in " ".join(text.splitlines()[1:]).replace("(", " ").split(")"):
        parts = tok.split()
        if len(parts) == 2:
            vals[parts[0]] = float(parts[1])
    xs = [vals[k] for k in sorted((k for k in vals if k[0] == "X"), key=lambda k: int(k[2:]))]
    ys = [vals[k] for k in sorted((k for k in vals if k[0] == "Y"), key=lambda k: int(k[2:]))]
    return xs, ys


def _confirmed(onnx_path: Path, prop: Path, x: list[float], y: list[float]) -> bool:
    """Does onnxruntime, run here, reproduce Y at X, and does (X, Y) violate the property?"""
    import numpy as np
    import onnxruntime as ort

    from checker.io.vnnlib import read_vnnlib
    xf = np.array(x, dtype=np.float32)
    sess = ort.InferenceSession(str(onnx_path), providers=["CPUExecutionProvider"])
    inp = sess.get_inputs()[0]
    shape = [d if isinstance(d, int) and d > 0 else 1 for d in inp.shape]
    y_ort = np.asarray(sess.run(None, {inp.name: xf.reshape(shape)})[0], dtype=np.float64).ravel()
    spec = read_vnnlib(str(prop))
    x64 = xf.astype(np.float64)[None]
    return bool(np.array_equal(np.array(y), y_ort)) and any(
        q.violated_at(x64, y_ort[None])[0] for q in spec.queries)


def _per_instance(rows, env: dict, prepare: bool, fresh_cache_each: bool, out_dir: Path):
    """Run every instance through run_instance.sh; per-instance (wall, rss, verdict, ok)."""
    out = []
    for k, (onnx_name, vnnlib_name, expected) in enumerate(rows):
        onnx_path = LINEARIZENN / "onnx" / onnx_name
        prop = LINEARIZENN / "vnnlib" / vnnlib_name
        e = dict(env)
        if fresh_cache_each:
            e["CHECKER_CACHE_DIR"] = tempfile.mkdtemp(dir=out_dir, prefix="cache-")
        prep_s = 0.0
        if prepare:
            prep_s, _, rc, err = _timed(["bash", str(SCRIPTS / "prepare_instance.sh"), "v1",
                                         "linearizenn", str(onnx_path), str(prop)], e)
            if rc != 0:
                raise RuntimeError(f"prepare_instance.sh failed on {vnnlib_name}: {err}")
        res = out_dir / f"res_{k}.txt"
        wall, rss, rc, err = _timed(["bash", str(SCRIPTS / "run_instance.sh"), "v1",
                                     "linearizenn", str(onnx_path), str(prop), str(res), "900"], e)
        text = res.read_text() if res.exists() else ""
        verdict = text.splitlines()[0] if text else f"none (rc {rc}: {err.strip()[-200:]})"
        ok = verdict == expected and (verdict != "sat" or _confirmed(onnx_path, prop, *_parse_sat(text)))
        out.append((wall, rss, verdict, ok, prep_s))
    return out


def _summary_row(name: str, runs) -> str:
    walls = [r[0] for r in runs]
    right = sum(r[3] for r in runs)
    return (f"| {name} | {sum(walls):.1f} | {statistics.median(walls):.2f} | {max(walls):.2f} | "
            f"{max(r[1] for r in runs) / 1024:.0f} | {right}/{len(runs)} |")


def run(limit: int | None = None) -> str:
    """Markdown section with total/median wall time and peak memory for the three protocols.

    ``limit`` (or $BENCH_CHECKER_LIMIT) runs only the first instances: a smoke test of this
    script, never a reported figure (the section then says so).
    """
    if not LINEARIZENN.exists():
        return "## checker\n\nskipped: ../shared/vnncomp2024/linearizenn is not present.\n"
    rows = _expected()
    limit = limit or int(os.environ.get("BENCH_CHECKER_LIMIT", "0")) or None
    rows = rows[:limit] if limit else rows
    lines = [f"## checker: linearizenn (VNN-COMP 2024), {len(rows)} instances", ""]
    if limit:
        lines += [f"**Smoke run on the first {len(rows)} instances only, not the benchmark.**", ""]
    with tempfile.TemporaryDirectory(prefix="bench_checker_") as tmp:
        tmp_dir = Path(tmp)
        env = dict(os.environ, CHECKER_CACHE_DIR=str(tmp_dir / "cache"))
        env.pop("CHECKER_DEVICE", None)
        prepared = _per_instance(rows, env, prepare=True, fresh_cache_each=False, out_dir=tmp_dir)
        cold = _per_instance(rows, env, prepare=False, fresh_cache_each=True, out_dir=tmp_dir)
        benv = dict(env, CHECKER_CACHE_DIR=str(tmp_dir / "batch-cache"))
        csv_path = LINEARIZENN / "instances.csv"
        if limit:                      # same rows, in a csv next to the benchmark's files
            csv_path = tmp_dir / "instances.csv"
            csv_path.write_text("".join(f"{LINEARIZENN / 'onnx' / o},{LINEARIZENN / 'vnnlib' / v},"
                                        f"900\n" for o, v, _ in rows))
        with open(tmp_dir / "batch.jsonl", "w") as fh:
            t_batch, rss_batch, rc, err = _timed(
                [sys.executable, "-m", "checker", "batch", str(csv_path), "--json"], benv,
                stdout=fh)
        batch_out = (tmp_dir / "batch.jsonl").read_text()
    objs = [json.loads(line) for line in batch_out.splitlines() if line.strip()]
    by_name = {o["vnnlib"].split("/")[-1]: o for o in objs if "result" in o}
    batch_ok = 0
    for o_name, v, e in rows:
        o = by_name.get(v, {})
        if o.get("result") == e and (e != "sat" or _confirmed(
                LINEARIZENN / "onnx" / o_name, LINEARIZENN / "vnnlib" / v,
                o["counterexample"]["X"], o["counterexample"]["Y"])):
            batch_ok += 1
    batch_secs = [o["seconds"] for o in by_name.values()]
    lines += [
        "Whole process per instance, sequential; wall time around the whole script; peak memory "
        "= max RSS of the process tree. Timings are noisy: the machine's 2 cores are shared with "
        "other jobs.", "",
        "| protocol | total s | median s | max s | peak MiB | right |",
        "|---|---|---|---|---|---|",
        _summary_row("run_instance.sh after prepare_instance.sh (competition protocol)",
                     prepared),
        _summary_row("run_instance.sh, no preparation (empty cache each time)", cold),
        f"| one `checker batch` process (cold cache) | {t_batch:.1f} | "
        f"{statistics.median(batch_secs) if batch_secs else float('nan'):.2f} | "
        f"{max(batch_secs) if batch_secs else float('nan'):.2f} | {rss_batch / 1024:.0f} | "
        f"{batch_ok}/{len(rows)} |",
        "",
        f"prepare_instance.sh (untimed in the competition): total {sum(r[4] for r in prepared):.1f}"
        f" s, median {statistics.median(r[4] for r in prepared):.2f} s. Target: <= 90 s total "
        f"through run_instance.sh; VNN-COMP 2025's fastest tool took 179 s (median 3.0 s) on "
        f"the competition's machines. Batch exit status {rc}.",
    ]
    wrong = [(v, r[2]) for (_, v, e), r in zip(rows, prepared) if not r[3]]
    if wrong:
        lines += ["", f"WRONG or unconfirmed (prepared protocol): {wrong}"]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run())

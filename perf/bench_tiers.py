"""The tiered TaxiNet benchmarks' difficulty tiers: does each tier separate Marabou from the checker?

For each tiered folder present (``benchmarks/vnncomp_taxinet_default``; the paper's folder when
``make benchmark-folder-paper`` has built it in ``build/``), seed 0 is drawn into a temporary
copy with the folder's own ``generate_properties.py``, and ``$BENCH_TIERS_PER_TIER`` instances
(default 2) of each (tier, verdict) of the draw are decided by both tools, one process per
instance, sequentially, with the instance timeout: ``checker verify NET PROP --json`` and
Marabou through :mod:`perf.marabou_runner` (a bench-only dependency, ``requirements-bench.lock``;
its column says why when maraboupy does not import). Each verdict is compared with the
construction's (``expected``); a checker ``sat`` is replayed with onnxruntime.

The tiers *separate* the tools where, on some tier, one solves fewer of the sample than the
other, or both solve all and the medians differ by more than a factor 3.
"""
from __future__ import annotations

import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from perf.bench_acasxu import _process

ROOT = Path(__file__).resolve().parents[1]
FOLDERS = (ROOT / "benchmarks" / "vnncomp_taxinet_default",
           ROOT / "build" / "vnncomp_taxinet_paper")
TIERS = ("easy", "medium", "hard")


def draw(folder: Path, tmp: Path, seed: int = 0) -> tuple[Path, list[dict]]:
    """Seed ``seed`` drawn in a copy of ``folder``: its 1.0/ and the drawn instances (kind, tier,
    onnx, vnnlib)."""
    dst = tmp / folder.name
    dst.mkdir()
    for name in ("generate_properties.py", "benchmark.json"):
        shutil.copy(folder / name, dst / name)
    shutil.copytree(folder / "network", dst / "network")
    proc = subprocess.run([sys.executable, "-I", "generate_properties.py", str(seed)], cwd=dst,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{folder}/generate_properties.py failed: {proc.stderr[-300:]}")
    sys.path.insert(0, str(dst))
    try:
        import importlib
        gp = importlib.import_module("generate_properties")
        insts = gp.draw(json.loads((dst / "benchmark.json").read_text()), seed)
    finally:
        sys.path.remove(str(dst))
        sys.modules.pop("generate_properties", None)
    rows = (dst / "1.0" / "instances.csv").read_text().splitlines()
    out = []
    for inst, row in zip(insts, rows):
        onnx_rel, prop_rel, timeout = row.split(",")
        out.append({"kind": inst["kind"], "tier": inst["tier"], "timeout": float(timeout),
                    "onnx": dst / "1.0" / onnx_rel, "vnnlib": dst / "1.0" / prop_rel})
    return dst, out


def sample(insts: list[dict], per_tier: int) -> list[dict]:
    """The first ``per_tier`` drawn instances of each (tier, verdict)."""
    out = []
    for tier in TIERS:
        for kind in ("unsat", "sat"):
            out += [i for i in insts if i["tier"] == tier and i["kind"] == kind][:per_tier]
    return out


def _checker(inst: dict) -> tuple[float, str, bool]:
    from perf.bench_checker import _confirmed
    wall, _, text, rc = _process([sys.executable, "-m", "checker", "verify", str(inst["onnx"]),
                                  str(inst["vnnlib"]), "--timeout", f"{inst['timeout']:g}",
                                  "--json"], inst["timeout"])
    try:
        obj = json.loads(text.strip().splitlines()[-1])
        verdict = obj["result"]
    except (IndexError, ValueError, KeyError):
        return wall, f"none (rc {rc})", False
    ok = verdict == inst["kind"] and (verdict != "sat" or _confirmed(
        inst["onnx"], inst["vnnlib"], obj["counterexample"]["X"], obj["counterexample"]["Y"]))
    return wall, verdict, ok


def _marabou(inst: dict) -> tuple[float, str, bool]:
    wall, _, text, rc = _process([sys.executable, "-m", "perf.marabou_runner", str(inst["onnx"]),
                                  str(inst["vnnlib"]), f"{inst['timeout']:g}"], inst["timeout"])
    verdict = text.strip().splitlines()[-1] if text.strip() else f"none (rc {rc})"
    return wall, verdict, verdict == inst["kind"]


def marabou_missing() -> str | None:
    """Why Marabou cannot run here, or None."""
    probe = subprocess.run([sys.executable, "-c", "import maraboupy.Marabou"],
                           capture_output=True, text=True)
    return None if probe.returncode == 0 else (
        "maraboupy does not import in this venv (install it with `pip install -r "
        "requirements-bench.lock`)")


def separation(results: list[dict]) -> dict[str, str]:
    """Per tier: which tool the tier favours, from the sample (see the module docstring)."""
    out = {}
    for tier in TIERS:
        sel = [r for r in results if r["tier"] == tier]
        if not sel or any(r["marabou"] is None for r in sel):
            continue
        solved = {t: sum(r[t][1] in ("sat", "unsat") for r in sel) for t in ("checker", "marabou")}
        med = {t: statistics.median(r[t][0] for r in sel) for t in ("checker", "marabou")}
        if solved["checker"] != solved["marabou"]:
            best = max(solved, key=solved.get)
            out[tier] = f"separates: {best} solves {solved[best]}/{len(sel)}, the other " \
                        f"{min(solved.values())}/{len(sel)}"
        elif max(med.values()) > 3 * min(med.values()):
            best = min(med, key=med.get)
            out[tier] = f"separates by time: {best} {med[best]:.1f} s median against " \
                        f"{max(med.values()):.1f} s (both solve {solved['checker']}/{len(sel)})"
        else:
            out[tier] = f"does not separate (both {solved['checker']}/{len(sel)}, medians " \
                        f"{med['checker']:.1f} / {med['marabou']:.1f} s)"
    return out


def run(per_tier: int | None = None) -> str:
    """Markdown section: per sampled instance, both tools' verdicts and times; per tier the
    separation."""
    per_tier = per_tier or int(os.environ.get("BENCH_TIERS_PER_TIER", "2"))
    folders = [f for f in FOLDERS if (f / "benchmark.json").is_file()
               and "instances" in json.loads((f / "benchmark.json").read_text())]
    if not folders:
        return "## tiers\n\nskipped: no tiered benchmark folder is present.\n"
    missing = marabou_missing()
    lines = [f"## tiers: the tiered TaxiNet benchmarks, {per_tier} instance(s) per tier and "
             "verdict of seed 0", "",
             "One process per instance, sequential, the instance timeout; each cell is the "
             "verdict then wall seconds (`WRONG`: a verdict that contradicts the construction).",
             ""]
    with tempfile.TemporaryDirectory() as tmp:
        for folder in folders:
            _, insts = draw(folder, Path(tmp))
            results = []
            for inst in sample(insts, per_tier):
                ours = _checker(inst)
                theirs = None if missing else _marabou(inst)
                results.append({**inst, "checker": ours, "marabou": theirs})
            lines += [f"### {folder.name}", "", "| instance | tier | expected | checker | "
                      "Marabou |", "|---|---|---|---|---|"]
            for r in results:
                cells = []
                for res in (r["checker"], r["marabou"]):
                    if res is None:
                        cells.append("-")
                        continue
                    wrong = " WRONG" if res[1] in ("sat", "unsat") and not res[2] else ""
                    cells.append(f"{res[1]}{wrong} {res[0]:.1f}")
                lines.append(f"| {r['vnnlib'].name} | {r['tier']} | {r['kind']} | {cells[0]} | "
                             f"{cells[1]} |")
            lines.append("")
            if missing:
                lines += [f"Marabou: not run: {missing}.", ""]
            for tier, text in separation(results).items():
                lines.append(f"- {tier}: {text}")
            lines.append("")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(run())

"""README and difficulty plot of a tiered benchmark folder (a ``benchmark.json`` with an
``instances`` table, :mod:`vnngen.tiers`)."""
from __future__ import annotations

import os

__all__ = ["tiered_readme", "write_plot", "PLOT"]

PLOT = "checker_times.svg"


def _median(values: list[float]) -> float:
    v = sorted(values)
    return v[len(v) // 2] if v else 0.0


def _tier_table(rows: list[dict], seconds_key: str = "seconds") -> list[str]:
    """Markdown rows: tier x verdict, count, median and max seconds."""
    out = ["| tier | verdict | instances | median s | max s |", "|---|---|---|---|---|"]
    for tier in ("easy", "medium", "hard"):
        for kind in ("unsat", "sat"):
            sel = [r[seconds_key] for r in rows if r["tier"] == tier and r["kind"] == kind]
            if sel:
                out.append(f"| {tier} | {kind} | {len(sel)} | {_median(sel):.1f} | "
                           f"{max(sel):.1f} |")
    return out


def write_plot(folder: str, config: dict, drawn: list[dict]) -> str:
    """DIR/checker_times.svg: the checker's seconds on every calibrated instance (by tier and
    verdict) and on the seed-0 draw; deterministic bytes (no date, fixed hash salt)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    matplotlib.rcParams["svg.hashsalt"] = "nncs-conformance"
    rows = config["instances"]
    fig, ax = plt.subplots(figsize=(8, 3.6))
    ys = {"easy": 0, "medium": 1, "hard": 2}
    for kind, marker, colour in (("unsat", "o", "tab:blue"), ("sat", "^", "tab:red")):
        sel = [r for r in rows if r["kind"] == kind]
        ax.scatter([r["seconds"] for r in sel], [ys[r["tier"]] + 0.12 for r in sel],
                   marker=marker, color=colour, alpha=0.6, label=f"calibration, {kind}")
        d = [r for r in drawn if r["expected"] == kind]
        ax.scatter([r["seconds"] for r in d], [ys[r["tier"]] - 0.12 for r in d], marker=marker,
                   facecolors="none", edgecolors=colour, label=f"seed 0 rerun, {kind}")
    for _, lo, _ in config["tiers"][1:]:
        ax.axvline(lo, color="grey", lw=0.8, ls=":")
    ax.axvline(config["timeout_s"], color="black", lw=1.0, label="timeout")
    ax.set_xscale("log")
    ax.set_yticks(list(ys.values()), list(ys))
    ax.set_xlabel("built-in checker, wall seconds (shared 2-core machine, loaded)")
    ax.set_title(f"{config['name']}: difficulty tiers")
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    path = os.path.join(folder, PLOT)
    fig.savefig(path + ".tmp", format="svg", metadata={"Date": None})
    plt.close(fig)
    os.replace(path + ".tmp", path)
    return path


def _findings(config: dict) -> list[str]:
    """What the calibration runs found beyond the table (``calibration_runs``)."""
    c = config.get("calibration_runs")
    if not c:
        return []
    lines = ["### What the calibration found", "",
             f"{c['runs']} checker runs ({c['wall_s'] / 60:.0f} min of wall time): "
             f"{c['unsat_proved']} of {c['unsat_rungs']} unsat rungs proved in time, "
             f"{c['unsat_undecided']} not (the twin found sat, a timeout or unknown: dropped, "
             f"and every tighter rung of the cell with them); {c['sat_found']} of {c['sat_candidates']} sat candidates "
             f"found within the {config.get('sat_probe_s', config['timeout_s']):g} s sat "
             f"budget, {c['sat_missed']} not (sat by construction, their witness replayed "
             "with onnxruntime, but not drawn: the checker leaves them unsolved).", ""]
    if c["edges"]:
        lines += ["Where the checker's time rises: per cell, the tightest rung it proved and the "
                  "loosest it did not decide.", "",
                  "| cell | proved mu | seconds (CPU) | undecided mu | checker |",
                  "|---|---|---|---|---|"]
        for e in c["edges"]:
            lines.append(f"| {e['cell']} | {e['proved_mu']:.4g} | {e['proved_s']:.1f} "
                         f"({e['proved_cpu_s']:.1f}) | {e['undecided_mu']:.4g} | "
                         f"{e['undecided']} {e['undecided_s']:.0f} s |")
        lines.append("")
    return lines


def tiered_readme(config: dict, rows: list[dict], origin: str, license_note: str,
                  command: str) -> str:
    """README.md of a tiered folder: what an instance asks, how the tiers and verdicts are made,
    the calibration's distribution and the checker's table on seed 0."""
    n_sat, n_unsat = config["n_sat"], config["n_unsat"]
    n = n_sat + n_unsat
    table = config["instances"]
    solved = [r for r in rows if r["verdict"] in ("sat", "unsat")]
    above = [r for r in rows if r["seconds"] > 30.0]
    loads = [r["load"] for r in table]
    tiers = ", ".join(f"{name} {lo:g}-{hi:g} s" if hi else f"{name} >= {lo:g} s"
                      for name, lo, hi in config["tiers"])
    mix = config["mix"]
    lines = [
        f"# VNN-COMP benchmark `{config['name']}`: conformance of per-cell linear controller "
        "models, in difficulty tiers", "",
        "Each instance asks whether a cell's linear model of the TaxiNet controller, "
        "phi ~= a.s + b + u with u in U, holds on the cell's region gamma x latents (the "
        "region a continuous-time reachability analysis uses the model on): **sat** = some input "
        "makes NN(x) - (a.s + b) leave U; **unsat** = it never does. The cells are drawn from "
        f"every cell model of a whole-grid run ({config['models_source']}); U is set around "
        "the residual's range on the region, closer or farther, to make the built-in checker work "
        "longer or shorter (the tiers below say how far that went).", "",
        "## Network", "",
        f"- `{config['network']}` (sha256 `{config['network_sha256']}`): {origin}",
        f"- licence: {license_note} (see `LICENSE`)",
        "- each instance ships its own plain chain network (`onnx/`): the controller's Gemm/Relu "
        "layers with the input carried through them as x - lb and the cell's slope folded into "
        "the last layer: Y_0 = NN(x) - w.(x - lb), Y_1 = -Y_0; Gemm and Relu only, opset 13, "
        "float32. Property: the input box and `(or (and (>= Y_0 c0)) (and (>= Y_1 c1)))`, c0 "
        "and c1 in exact rationals rounded down (`vnngen check --portable` checks the "
        "readers' conventions of alpha-beta-CROWN, nnenum, NeuralSAT and the scoring script).",
        "",
        "## Instances and their verdicts", "",
        f"`python generate_properties.py SEED` (numpy and onnx only) draws {n} instances "
        f"({n_sat} sat, {n_unsat} unsat) without replacement from the {len(table)} calibrated "
        "instances of `benchmark.json` (`instances`), split over the tiers by its `mix` (unsat: "
        + ", ".join(f"{t} {v:.0%}" for t, v in mix["unsat"].items()) + "; sat: "
        + ", ".join(f"{t} {v:.0%}" for t, v in mix["sat"].items()) +
        ", a tier short of instances passing its share on), and writes `1.0/` (VNN-LIB 1.0) "
        "and `2.0/` (the 2.0 twin), each with `onnx/`, `vnnlib/` and `instances.csv` (no "
        f"header, {config['timeout_s']:g} s each, {n * config['timeout_s']:g} s in all <= 6 h). "
        "A drawn instance is written exactly as calibrated (its thresholds are re-derived and "
        "compared); the same seed gives byte-identical files.", "",
        "Sound by construction:", "",
        "- **unsat**: the built-in checker proved, at calibration, the instance's *twin* whose U "
        f"is {config['margin']:g} narrower on both sides (`proof.U_proved`). The published U "
        f"is that proved U widened by {config['margin']:g}, so on the whole input box the "
        f"residual stays at least {config['margin']:g} inside it: no input violates the property "
        "even within the scoring script's 1e-4 tolerance or float32 rounding. U itself is "
        f"[N - mu W, M + mu W] around the best minimum N and maximum M a search found (uniform "
        "samples, every corner, projected gradient; W = M - N), for mu on a ladder "
        f"({', '.join(f'{v:g}' for v in config['ladder'])}, then steps of 1/1.3 and "
        "bisections towards the first rung the checker does not decide): the smaller mu, the "
        "harder the proof.",
        "- **sat**: near the boundary. The search's maximum (or minimum) lies at an interior point "
        "that beats every corner and every uniform sample by a gap g; the U side is set "
        + " or ".join(f"{v:g}" for v in config["sat_depths"]) +
        " g inside it, so only a small interior pocket violates (no "
        "corner and no sample does: a corner or sampling attack misses it). The point "
        "(`witness_x`) is replayed with onnxruntime on the published network at calibration "
        "and re-checked in float64 by `generate_properties.py`; the checker's own "
        "counterexample was replayed with onnxruntime too.", "",
        "## Difficulty tiers", "",
        f"Tiers by the built-in checker's wall seconds at calibration ({tiers}; an instance is "
        f"kept only if decided at least {config['guard_s']:g} s before the "
        f"{config['timeout_s']:g} s timeout). Measured one instance at a time on the project's "
        "shared 2-core machine under load (load average "
        f"{min(loads):.1f}-{max(loads):.1f}, recorded per instance; OPENBLAS_NUM_THREADS=1): an "
        "idle machine decides them faster (`cpu_seconds` in `benchmark.json` is the CPU time "
        "the checker used, close to the idle wall time).", "",
        *_tier_table(table), "",
        f"![checker seconds per tier]({PLOT})", "",
        *_findings(config), 
        "## The built-in checker on seed 0", "",
        f"`{command}` reruns the checker on seed 0's draw (`checker.instance.run_instance`, one "
        "instance at a time, the instance timeout, the same loaded machine): "
        f"{len(solved)}/{len(rows)} solved within the timeout, "
        f"{len(above)}/{len(rows)} ({len(above) / max(1, len(rows)):.0%}) above 30 s, median "
        f"{_median([r['seconds'] for r in rows]):.1f} s; every verdict equals the expected one "
        "where the table says yes. The sat counterexamples are in `1.0/counterexamples/` in the "
        "scoring script's format (Y from onnxruntime on the submitted network).", "",
        "| instance | tier | expected | checker | seconds | agrees |",
        "|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {os.path.basename(r['vnnlib'])} | {r['tier']} | {r['expected']} | "
                     f"{r['verdict']} | {r['seconds']:.2f} | "
                     f"{'yes' if r['verdict'] == r['expected'] else 'no'} |")
    lines += ["", "## Rebuild", "",
              "`python -m vnngen.tiers --run RUN --out DIR` recomputes the table from a whole-grid "
              "run (every checker run is kept in `calibration.jsonl`, so a rerun recomputes "
              "nothing); `python -m vnngen.submission --out DIR` (or the Makefile's target) "
              "redraws seed 0 and reruns the checker for the table above.", ""]
    return "\n".join(lines)

"""Difficulty tiers of a VNN-COMP benchmark, calibrated by the built-in checker on whole-grid cells.

``python -m vnngen.tiers --run RUN --out DIR`` draws ``--cells`` cells from every cell model of a
reach run (the whole grid), builds candidate instances on each cell's region gamma x latents and
times the built-in checker on them, one at a time, each within the instance timeout; every run
is kept in ``DIR/calibration.jsonl`` (keyed by the files' numbers), so a rerun or a killed run
recomputes nothing. The instances the checker decided become ``DIR/benchmark.json``'s table,
which ``generate_properties.py SEED`` draws from (numpy and onnx only).

The candidates of one cell, after a search of its residual r = NN(x) - (a.s + b) on the region
(:mod:`vnngen.residual_search`: samples, corners, projected gradient; best max M and min N,
W = M - N):

- **unsat**, a ladder ``U = [N - mu W, M + mu W]`` for mu in :data:`LADDER` (loosest first; it
  stops after the first rung the checker does not prove, or proves in more than
  :data:`STOP_S` seconds: tighter ones are harder still and most would time out). Sound by construction: the checker proves the *twin* U shrunk by :data:`MARGIN` on
  both sides (thresholds MARGIN lower); the published instance is the twin widened back by
  MARGIN, so on its whole input box the residual stays at least MARGIN inside the published U
  (a bound, not a sample), and no point can violate it even within the scoring script's 1e-4
  tolerance and float32 rounding.
- **sat** near the boundary, where the search's maximum (or minimum) lies at an interior point
  that beats every corner and every uniform sample by a gap g: the U side is set
  :data:`SAT_DEPTHS` g inside the best value, so the violating inputs form a small interior
  pocket a corner or sampling attack misses (checked: no corner and no sample violates it);
  the search's point is the witness, replayed with onnxruntime on the published network, and
  the checker's own counterexample is replayed the same way.

Tiers come from the checker's wall-clock seconds on this machine (:data:`TIERS`; the load average
is recorded with each run): an instance is kept only if the checker decided it within
``timeout - GUARD_S`` seconds, so a rerun under a similar load still decides it in time.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from vnngen import _portable
from vnngen.residual_search import Extremes, ResidualModel, search
from vnngen.tiers_runs import CalibrationCache, instance_key, replay_witness, run_probe

__all__ = ["TIERS", "LADDER", "MARGIN", "SAT_DEPTHS", "SAT_PROBE_S", "GUARD_S", "ADAPTIVE", "STEP", "BISECT", "next_mu", "tier_of", "Candidate",
           "unsat_candidate", "sat_candidates", "calibrate_tiers", "main"]

TIERS = (("easy", 0.0, 5.0), ("medium", 5.0, 60.0), ("hard", 60.0, float("inf")))
LADDER = (0.3, 0.05)    # fixed rungs (easy, then easy or medium under load); then ADAPTIVE more
ADAPTIVE = 8
STEP = 1.3              # each adaptive rung's mu is the last proved one / STEP
BISECT = 5              # then rungs between the last proved one and the tightest failure
MARGIN = 1e-3           # output units (deg): 10x the scoring tolerance, >> float32 rounding
SAT_DEPTHS = (0.25, 0.5)  # the sat U side lies these fractions of the interior gap inside the max
SAT_PROBE_S = 30.0       # the checker's budget on a sat candidate (a pocket it finds in time)
GUARD_S = 15.0          # kept only if decided this many seconds before the timeout


def tier_of(seconds: float) -> str:
    """The tier name of a checker time (seconds)."""
    for name, lo, hi in TIERS:
        if lo <= seconds < hi:
            return name
    raise ValueError(f"no tier for {seconds} s")


@dataclass(frozen=True)
class Candidate:
    """One instance to calibrate: the published U, and for unsat the twin the checker proves."""

    cell: dict                  # the cell model entry (id, index, box, gamma, slope, intercept, U)
    kind: str                   # "sat" | "unsat"
    U: tuple[float, float]      # the published instance's U
    probe_U: tuple[float, float]  # what the checker runs: U (sat) or U shrunk by MARGIN (unsat)
    label: str                  # "mu=0.015" or "sat-upper"
    witness_x: tuple | None = None  # sat: the search's interior point (network units)


def region_box(cell: dict, contract) -> np.ndarray:
    """gamma x latents in network units (the latents first, as the controller reads them)."""
    lat = list(zip(contract.latent_low, contract.latent_high))
    sta = [(lo / s, hi / s) for (lo, hi), s in zip(cell["gamma"], contract.state_scale)]
    return np.asarray(lat + sta, dtype=np.float64)


def residual_model(layers, cell: dict, contract) -> ResidualModel:
    """The cell's residual r(x) = NN(x) - (a.s + b) on network inputs."""
    return ResidualModel(tuple(layers), np.asarray(cell["slope"], dtype=np.float64),
                         float(cell["intercept"]), np.asarray(contract.state_scale, np.float64),
                         len(contract.latent_low))


def unsat_candidate(cell: dict, ext: Extremes, mu: float) -> Candidate:
    """The unsat instance of one cell at ladder value ``mu``."""
    width = ext.max_value - ext.min_value
    u = (ext.min_value - mu * width, ext.max_value + mu * width)
    return Candidate(cell, "unsat", u, (u[0] + MARGIN, u[1] - MARGIN), f"mu={mu:.4g}")


def next_mu(proved: list[tuple[float, float]], failed: float | None) -> float | None:
    """The next ladder value after the fixed rungs: :data:`STEP` below the last proved one, or
    halfway (geometrically) to the tightest failure when that is closer; None once the last
    rung reached the hard tier. Small steps on purpose: the checker's time grows steeply as mu
    shrinks (one cell: 4 s at mu 0.05, past 120 s at 0.032), and a rung past the timeout costs
    the whole timeout while one below it is a medium instance of its own."""
    mu_p, t_p = proved[-1]
    if t_p >= TIERS[2][1]:
        return None
    guess = mu_p / STEP
    if failed is not None and guess <= failed * 1.05:
        guess = float(np.sqrt(mu_p * failed))
        if guess >= mu_p / 1.05:
            return None
    return guess


def sat_candidates(cell: dict, ext: Extremes) -> list[Candidate]:
    """The boundary sat instances of one cell: on each side whose best value beats every
    corner and sample by a gap g of at least 20 MARGIN, the U side at each of
    :data:`SAT_DEPTHS` g inside the best value (the other side loose)."""
    width = ext.max_value - ext.min_value
    up_gap = ext.max_value - max(ext.corner_max, ext.sample_max)
    lo_gap = min(ext.corner_min, ext.sample_min) - ext.min_value
    out = []
    for depth in SAT_DEPTHS:
        if up_gap >= 20 * MARGIN:
            u = (ext.min_value - 0.05 * width, ext.max_value - depth * up_gap)
            out.append(Candidate(cell, "sat", u, u, f"sat-upper-{depth:g}",
                                 tuple(float(v) for v in ext.max_x)))
        if lo_gap >= 20 * MARGIN:
            u = (ext.min_value + depth * lo_gap, ext.max_value + 0.05 * width)
            out.append(Candidate(cell, "sat", u, u, f"sat-lower-{depth:g}",
                                 tuple(float(v) for v in ext.min_x)))
    return out


def numbers(cand: Candidate, u, contract) -> dict:
    """The portable numbers of ``cand`` with residual bound ``u`` on its region."""
    lat = list(zip(contract.latent_low, contract.latent_high))
    return _portable.cell_numbers(cand.cell["slope"], cand.cell["intercept"], list(u),
                                  cand.cell["gamma"], lat, contract.state_scale)


def _entry(cand: Candidate, num: dict, probe: dict, ext: Extremes) -> dict:
    """The table row of a decided candidate."""
    cell = cand.cell
    row = {"cell": cell["id"], "index": list(cell["index"]), "kind": cand.kind,
           "label": cand.label, "tier": tier_of(probe["seconds"]),
           "seconds": probe["seconds"], "cpu_seconds": probe["cpu_seconds"],
           "load": probe["load"], "state_box": [list(r) for r in cell["gamma"]],
           "U": list(cand.U), "c0": num["c0"], "c1": num["c1"],
           "search": {"max": ext.max_value, "min": ext.min_value,
                      "corner_max": ext.corner_max, "corner_min": ext.corner_min,
                      "sample_max": ext.sample_max, "sample_min": ext.sample_min}}
    if cand.kind == "unsat":
        row["proof"] = {"by": "built-in checker", "U_proved": list(cand.probe_U),
                        "margin": MARGIN}
    else:
        row["witness_x"] = list(cand.witness_x)
    return row


class NotCached(Exception):
    """A probe that is not in the cache, with ``cached_only`` set."""


def _probe_cached(layers, cand: Candidate, contract, cache: CalibrationCache,
                  timeout_s: float, tmp: str) -> tuple[dict, dict]:
    """(published numbers, checker record of the probe) of one candidate, from the cache or run
    (:class:`NotCached` instead when the cache is read-only)."""
    pub, probe_num = numbers(cand, cand.U, contract), numbers(cand, cand.probe_U, contract)
    key = instance_key(probe_num)
    probe = cache.get(key)
    if probe is None and cache.read_only:
        raise NotCached(cand.label)
    if probe is None:
        probe = {"key": key, "cell": cand.cell["id"], "label": cand.label,
                 **run_probe(layers, probe_num, timeout_s, tmp)}
        cache.put(probe)
    return pub, probe


def calibrate_cell(layers, cell: dict, contract, cache: CalibrationCache, timeout_s: float,
                   tmp: str, log: Callable[[str], None],
                   sat_cache: CalibrationCache | None = None) -> list[dict]:
    """Every decided candidate of one cell: the unsat ladder (fixed rungs, then up to
    :data:`ADAPTIVE` rungs aimed at the hard tier), then the boundary sat."""
    model = residual_model(layers, cell, contract)
    ext = search(model, region_box(cell, contract))
    sat_cache = sat_cache or cache
    kept: list[dict] = []
    proved: list[tuple[float, float]] = []
    failed: float | None = None

    def say(cand: Candidate, probe: dict) -> None:
        log(f"{cell['id']} {cand.label}: {probe['verdict']} {probe['seconds']:.1f} s "
            f"(cpu {probe['cpu_seconds']:.1f} s, load {probe['load']:.1f})")

    # rungs of this cell that already failed (an earlier ladder): a tighter rung is skipped
    known = [float(r["label"][3:]) for r in cache.rows.values()
             if r.get("cell") == cell["id"] and str(r.get("label", "")).startswith("mu=")
             and (r["verdict"] != "unsat" or r["seconds"] > timeout_s - GUARD_S)]
    queue = [(mu, False) for mu in LADDER]          # (mu, adaptive rung?)
    n_adaptive = n_bisect = 0
    while queue:
        mu, adaptive = queue.pop(0)
        if known and mu <= max(known) * 1.0001:      # this or a looser rung failed before
            log(f"{cell['id']} mu={mu:.4g}: not run (mu={max(known):.4g} failed before)")
            mu, ok = max(known), False
        else:
            cand = unsat_candidate(cell, ext, mu)
            try:
                pub, probe = _probe_cached(layers, cand, contract, cache, timeout_s, tmp)
            except NotCached:
                break
            say(cand, probe)
            ok = probe["verdict"] == "unsat" and probe["seconds"] <= timeout_s - GUARD_S
        if ok:
            kept.append(_entry(cand, pub, probe, ext))
            proved.append((mu, probe["seconds"]))
        else:
            failed = mu if failed is None else max(failed, mu)
            if not proved:
                break                      # the loosest rung failed: no ladder on this cell
        if queue or not proved or proved[-1][1] >= TIERS[2][1]:
            continue
        if failed is not None and n_bisect < BISECT and proved[-1][0] > failed * 1.02:
            # the time jumps past the timeout within a small step of mu: halve the gap
            # (geometrically) between the last proved rung and the tightest failure
            queue.append((float(np.sqrt(proved[-1][0] * failed)), True))
            n_bisect += 1
        elif failed is None and n_adaptive < ADAPTIVE:
            nxt = next_mu(proved, failed)
            if nxt is not None:
                queue.append((nxt, True))
                n_adaptive += 1
    for sat in sat_candidates(cell, ext):
        pub = numbers(sat, sat.U, contract)
        slack = replay_witness(layers, pub, sat.witness_x)
        if not slack > 1e-4:
            log(f"{cell['id']} {sat.label}: witness slack {slack:.2g}, skipped")
            continue
        try:
            pub, probe = _probe_cached(layers, sat, contract, sat_cache, SAT_PROBE_S, tmp)
        except NotCached:
            continue
        say(sat, probe)
        if probe["verdict"] == "sat" and probe["ort_slack"] >= 0:
            entry = _entry(sat, pub, probe, ext)
            entry["witness_slack"] = slack
            kept.append(entry)
    return kept


def unsat_rows_from_cache(cell: dict, ext: Extremes, contract, cache: CalibrationCache,
                          timeout_s: float) -> list[dict]:
    """Every unsat row the cache proves for ``cell``, whatever ladder path ran it: each
    proved twin's U is read back from its thresholds, the published U is it widened by
    MARGIN, and the published thresholds are checked to lie at least MARGIN (to 1e-9
    relative) above the twin's on the same box and network, so the twin's proof carries
    over with the margin."""
    lat = list(zip(contract.latent_low, contract.latent_high))
    zero = _portable.cell_numbers(cell["slope"], cell["intercept"], [0.0, 0.0], cell["gamma"],
                                  lat, contract.state_scale)
    rows = []
    for rec in cache.rows.values():
        if rec.get("cell") != cell["id"] or not str(rec.get("label", "")).startswith("mu="):
            continue
        if rec["verdict"] != "unsat" or rec["seconds"] > timeout_s - GUARD_S:
            continue
        box, lb32, w32, c0_t, c1_t = json.loads(rec["key"])
        if [box, lb32, w32] != json.loads(json.dumps([zero["box"], zero["lb32"], zero["w32"]])):
            continue                               # another region or slope
        twin = (zero["c1"] - c1_t, c0_t - zero["c0"])
        u = (twin[0] - MARGIN, twin[1] + MARGIN)
        cand = Candidate(cell, "unsat", u, twin, rec["label"])
        pub = numbers(cand, u, contract)
        tol = MARGIN * (1 - 1e-9)
        if not (pub["c0"] - c0_t >= tol and pub["c1"] - c1_t >= tol):
            raise ValueError(f"{cell['id']} {rec['label']}: the published thresholds are not "
                             f"{MARGIN:g} above the proved twin's")
        if any(abs(r["U"][0] - u[0]) < 1e-4 and abs(r["U"][1] - u[1]) < 1e-4 for r in rows):
            continue                               # the same rung reached by two paths
        row = _entry(cand, pub, rec, ext)
        row["proof"].update(c0=c0_t, c1=c1_t)
        rows.append(row)
    return sorted(rows, key=lambda r: -(r["U"][1] - r["U"][0]))


def calibrate_tiers(models: list, network: str, contract, folder: str, timeout_s: float,
                    budget_s: float, log: Callable[[str], None] = print,
                    cached_only: bool = False, sat_only: bool = False) -> list[dict]:
    """The table rows of ``models`` (cell model entries), in their order, until ``budget_s``
    wall seconds are spent (cached runs cost nothing); ``cached_only``: from the cache alone
    (no checker run; a cell's ladder ends at its first probe the cache lacks)."""
    import onnx
    layers = _portable.affine_chain(onnx.load(network))
    path = os.path.join(folder, "calibration.jsonl")
    cache = CalibrationCache(path, read_only=cached_only or sat_only)
    sat_cache = CalibrationCache(path, read_only=cached_only) if sat_only else cache
    t0, rows = time.perf_counter(), []
    with tempfile.TemporaryDirectory() as tmp:
        for cell in models:
            if not cached_only and time.perf_counter() - t0 > budget_s:
                log(f"budget of {budget_s:.0f} s spent; {cell['id']} and later not calibrated")
                break
            if cached_only:
                ext = search(residual_model(layers, cell, contract), region_box(cell, contract))
                rows += unsat_rows_from_cache(cell, ext, contract, cache, timeout_s)
                rows += [r for r in calibrate_cell(layers, cell, contract, cache, timeout_s, tmp,
                                                   log, sat_cache) if r["kind"] == "sat"]
                continue
            rows += calibrate_cell(layers, cell, contract, cache, timeout_s, tmp, log, sat_cache)
    return rows


# Default share of each tier in one seed's draw (largest remainder; a tier the table lacks
# passes its share on): the hard unsat instances are what separates tools.
MIX = {"unsat": {"hard": 0.5, "medium": 0.25, "easy": 0.25},
       "sat": {"hard": 1 / 3, "medium": 1 / 3, "easy": 1 / 3}}


def main(argv: list[str] | None = None) -> int:
    """Entry point: ``python -m vnngen.tiers --run RUN --out DIR``."""
    from checker.cli_args import OneLineParser
    from checker.cli_boundary import run_cli
    p = OneLineParser(prog="python -m vnngen.tiers", description=__doc__.split("\n\n")[0],
                      formatter_class=argparse.RawDescriptionHelpFormatter,
                      epilog="example: python -m vnngen.tiers --run runs/default --out "
                      "benchmarks/vnncomp_taxinet_default --cells 12 --budget-min 40\n"
                      "then: python -m vnngen.submission --out DIR   (draws seed 0, the table)")
    p.add_argument("--run", required=True, metavar="RUN", help="reach run whose cells to draw")
    p.add_argument("--out", required=True, metavar="DIR", help="benchmark folder to write")
    p.add_argument("--network", metavar="PATH", help="controller ONNX (default: the run's)")
    p.add_argument("--cells", type=int, default=12, help="cells drawn from the grid (default 12)")
    p.add_argument("--seed", type=int, default=0, help="seed of the cell draw (default 0)")
    p.add_argument("--timeout", type=float, default=120.0, help="instance timeout, s (120)")
    p.add_argument("--budget-min", type=float, default=60.0,
                   help="wall minutes of checker runs at most (cached runs are free; 60)")
    p.add_argument("--cached-only", action="store_true",
                   help="write benchmark.json from calibration.jsonl alone (no checker run)")
    p.add_argument("--sat-only", action="store_true",
                   help="run only the sat candidates (the unsat ladders from the cache)")
    p.add_argument("--sat", type=int, default=8, help="sat instances per seed (default 8)")
    p.add_argument("--unsat", type=int, default=16, help="unsat instances per seed (16)")
    p.add_argument("--name", default="taxinet_default", help="benchmark name (file stems)")
    p.add_argument("--origin", default="", help="README: where the network comes from")
    p.add_argument("--source", default="", help="README: which run the cells come from "
                   "(default: the run folder's name and its number of cell models)")
    p.add_argument("--license-file", default="", help="LICENSE to ship (default: MIT, ours)")
    p.add_argument("--license-note", default="", help="README: the network's licence")
    a = p.parse_args(argv)
    return run_cli("vnngen.tiers", lambda: _calibrate_and_write(a))


def _calibrate_and_write(a: argparse.Namespace) -> int:
    from vnngen.models import model_json
    from vnngen.query import resolve_models, resolve_network, resolve_system
    from vnngen.submission import sample_cells
    sysm = resolve_system("taxinet", None, a.run)
    mset = resolve_models(sysm, None, a.run)
    net = resolve_network(a.network, mset)
    picked = sample_cells(list(mset.models), a.cells, a.seed)
    cells = [model_json(m) for m in mset.select(picked)]
    os.makedirs(a.out, exist_ok=True)
    rows = calibrate_tiers(cells, net, sysm.contract, a.out, a.timeout, a.budget_min * 60,
                           log=lambda s: print(s, flush=True), cached_only=a.cached_only,
                           sat_only=a.sat_only)
    from vnngen.tiers_config import write_config
    path = write_config(a.out, name=a.name, network=net, contract=sysm.contract, cells=cells,
                        rows=rows, n_sat=a.sat, n_unsat=a.unsat, timeout_s=a.timeout,
                        source=(a.source or f"reach run {os.path.basename(os.path.normpath(a.run))}"
                                f", {len(mset.models)} cell models")
                        + f"; {a.cells} cells drawn with seed {a.seed}",
                        origin=a.origin, license_file=a.license_file,
                        license_note=a.license_note)
    counts: dict = {}
    for r in rows:
        counts[(r["kind"], r["tier"])] = counts.get((r["kind"], r["tier"]), 0) + 1
    print(f"{path}: {len(rows)} instances: " + ", ".join(
        f"{k} {t} {n}" for (k, t), n in sorted(counts.items())))
    return 0


if __name__ == "__main__":
    sys.exit(main())

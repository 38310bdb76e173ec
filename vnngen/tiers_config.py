"""``benchmark.json`` of a tiered folder: the table, the draw's settings, and a summary of what
the calibration runs found (:mod:`vnngen.tiers` calibrates, this module writes)."""
from __future__ import annotations

import json
import os

from vnngen.tiers import (GUARD_S, LADDER, MARGIN, MIX, SAT_DEPTHS, SAT_PROBE_S, TIERS)
from vnngen.tiers_runs import CalibrationCache

__all__ = ["summary", "write_config"]


def summary(path: str, timeout_s: float) -> dict:
    """What the calibration runs found: counts, and per cell the loosest unsat rung the checker
    did not decide against the tightest one it did (how sharp its time's rise is)."""
    runs = list(CalibrationCache(path, read_only=True).rows.values())
    unsat = [r for r in runs if str(r.get("label", "")).startswith("mu=")]
    sat = [r for r in runs if not str(r.get("label", "")).startswith("mu=")]
    decided = [r for r in unsat if r["verdict"] == "unsat" and r["seconds"] <= timeout_s - GUARD_S]
    edges = []
    for cell in sorted({r["cell"] for r in unsat}):
        ok = [r for r in decided if r["cell"] == cell]
        bad = [r for r in unsat if r["cell"] == cell and r not in ok]
        if ok and bad:
            tight = min(ok, key=lambda r: float(r["label"][3:]))
            loose = max(bad, key=lambda r: float(r["label"][3:]))
            edges.append({"cell": cell, "proved_mu": float(tight["label"][3:]),
                          "proved_s": tight["seconds"], "proved_cpu_s": tight["cpu_seconds"],
                          "undecided_mu": float(loose["label"][3:]),
                          "undecided": loose["verdict"], "undecided_s": loose["seconds"]})
    return {"runs": len(runs), "wall_s": round(sum(r["seconds"] for r in runs), 1),
            "unsat_rungs": len(unsat), "unsat_proved": len(decided),
            "unsat_undecided": len(unsat) - len(decided),
            "sat_candidates": len(sat), "sat_found": sum(r["verdict"] == "sat" for r in sat),
            "sat_missed": sum(r["verdict"] != "sat" for r in sat), "edges": edges}


def write_config(folder: str, *, name: str, network: str, contract, cells: list[dict],
                 rows: list[dict], n_sat: int, n_unsat: int, timeout_s: float, source: str,
                 origin: str = "", license_file: str = "", license_note: str = "") -> str:
    """DIR/benchmark.json: the calibrated table the generator draws from (atomic write)."""
    from checker.io.digest import file_sha256
    used = {r["cell"] for r in rows}
    config = {"name": name, "network": f"network/{os.path.basename(network)}",
              "network_sha256": file_sha256(network), "system": "taxinet", "n_outputs": 1,
              "latent_low": list(contract.latent_low), "latent_high": list(contract.latent_high),
              "state_scale": list(contract.state_scale), "n_sat": n_sat, "n_unsat": n_unsat,
              "timeout_s": timeout_s, "models_source": source, "origin": origin,
              "license_note": license_note, "license_file": license_file,
              "tiers": [[n, lo, None if hi == float("inf") else hi] for n, lo, hi in TIERS],
              "mix": MIX, "margin": MARGIN, "ladder": list(LADDER), "sat_depths": list(SAT_DEPTHS),
              "guard_s": GUARD_S, "sat_probe_s": SAT_PROBE_S,
              "calibration_runs": summary(os.path.join(folder, "calibration.jsonl"), timeout_s),
              "cells": [c for c in cells if c["id"] in used], "instances": rows}
    os.makedirs(os.path.join(folder, "network"), exist_ok=True)
    import shutil
    dst = os.path.join(folder, config["network"])
    if os.path.abspath(network) != os.path.abspath(dst):
        shutil.copyfile(network, dst)
    path = os.path.join(folder, "benchmark.json")
    with open(path + ".tmp", "w", encoding="utf-8") as fh:
        json.dump(config, fh, indent=1)
    os.replace(path + ".tmp", path)
    return path

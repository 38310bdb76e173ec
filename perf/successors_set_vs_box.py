"""How many successor cells the final zonotope drops against its box (manual measurement).

Not part of ``make bench``: it reads a ∞ Hz run folder, draws ``--cells`` of its safe cells
at random (fixed seed), redoes each one's sound reach step (the stored γ, a, b and sampled U;
with ``--verified`` the proven ones instead), and counts the cells the final set's box meets
against the cells the zonotope itself meets (``reach.engine.reach_step.successors``). Every end state
of a dense simulation lies in a cell the set meets (``tests/reach/sets``), so the difference is
what the box test loses.

    python -m perf.successors_set_vs_box runs/paper-cert --cells 300 [--verified]
"""
from __future__ import annotations

import argparse
import json

import numpy as np


def measure(run_dir: str, n_cells: int, verified: bool, seed: int = 0) -> dict:
    """Box and set successor counts of ``n_cells`` random safe cells of ``run_dir``."""
    from reach.engine.reach_step.reachability import ReachOptions, reach_step_batch
    from reach.engine.reach_step.successors import successor_cells
    from reach.base.cells import models_by_cell
    from reach.systems.registry import build_system
    from reach.store.run_store import RunStore
    from reach.systems.linear_controller import LinearControllerModel

    with RunStore.open(run_dir) as st:
        meta = st.meta()
        models = models_by_cell(list(st.cells(meta.get("options_hash"))))
    system = build_system(meta["system"], tuple(meta["grid"]))
    if verified:
        ks = [k for k, m in models.items() if m.get("verified_status") == "verified"
              and not m.get("verified_leaves_grid")]
    else:
        ks = [k for k, m in models.items() if m["status"] == "ok" and not m["leaves_grid"]]
    rng = np.random.default_rng(seed)
    pick = sorted(int(k) for k in rng.choice(ks, min(n_cells, len(ks)), replace=False))

    def field(m: dict, name: str):
        v = m.get("verified_" + name) if verified else None
        return m[name] if v is None else v

    lin = [LinearControllerModel(np.asarray(field(models[k], "slope"), dtype=float),
                                 float(field(models[k], "intercept")),
                                 tuple(models[k]["verified_U"] if verified else models[k]["U"]))
           for k in pick]
    regions = [np.asarray(field(models[k], "gamma"), dtype=float) for k in pick]
    boxes = [np.asarray(models[k]["box"], dtype=float) for k in pick]
    results = reach_step_batch(system.plant, lin, boxes, system.step_s,
                               ReachOptions(**meta.get("reach_options", {})), regions)
    n_box = n_set = fewer = ok = 0
    for r in results:
        if not r.ok:
            continue
        ok += 1
        by_box, _ = successor_cells(system.grid, r.final_set, r.final_box, from_set=False)
        by_set, _ = successor_cells(system.grid, r.final_set, r.final_box, from_set=True)
        n_box, n_set = n_box + len(by_box), n_set + len(by_set)
        fewer += len(by_set) < len(by_box)
    return {"run": run_dir, "cells": ok, "verified": verified, "seed": seed,
            "box_cells": n_box, "set_cells": n_set,
            "set_over_box": round(n_set / max(n_box, 1), 4), "cells_with_fewer": fewer}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("run", help="a ∞ Hz run folder (reach run or reach certify)")
    ap.add_argument("--cells", type=int, default=300, help="random safe cells (300)")
    ap.add_argument("--verified", action="store_true",
                    help="the proven U and its region instead of the sampled ones")
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    print(json.dumps(measure(a.run, a.cells, a.verified, a.seed)))


if __name__ == "__main__":
    main()

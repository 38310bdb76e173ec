"""A certify folder's proven U against its sampled U, and its per-status counts (a store read).

Not part of ``make bench`` (it measures a finished or running ``reach certify`` folder): for
every cell with a ``verified`` U it takes width(proven U) / width(sampled U) and prints the
median, mean, 10th and 90th percentile, beside the counts of ``verified_status`` by proof
method. Reads the store only (safe beside a running certify).

    python -m perf.certified_u_ratio runs/paper-cert
"""
from __future__ import annotations

import argparse
import collections
import json

import numpy as np


def measure(run_dir: str) -> dict:
    """The ratio figures and the (method, status) counts of ``run_dir``."""
    from reach.cells import models_by_cell
    from reach.store import RunStore

    with RunStore.open(run_dir) as st:
        models = models_by_cell(list(st.cells(st.meta().get("options_hash"))))
    counts: collections.Counter = collections.Counter()
    ratios = []
    for m in models.values():
        counts[f"{m.get('verified_method')}/{m.get('verified_status')}"] += 1
        vu, u = m.get("verified_U"), m.get("U")
        if m.get("verified_status") == "verified" and vu and u and u[1] > u[0]:
            ratios.append((vu[1] - vu[0]) / (u[1] - u[0]))
    r = np.asarray(ratios)
    out: dict = {"run": run_dir, "cells": len(models), "counts": dict(counts),
                 "verified_with_ratio": int(r.size)}
    if r.size:
        out.update(median=float(np.median(r)), mean=float(r.mean()),
                   p10=float(np.percentile(r, 10)), p90=float(np.percentile(r, 90)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("run", help="a reach certify (or reach verify) folder")
    print(json.dumps(measure(ap.parse_args().run)))


if __name__ == "__main__":
    main()

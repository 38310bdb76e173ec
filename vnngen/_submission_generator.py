#!/usr/bin/env python3
"""generate_properties.py SEED: draw this benchmark's instances from the seed (VNN-COMP rule).

Standalone (Python >= 3.8, numpy and onnx only, the organisers' pins): ``python -m
vnngen.submission`` writes this file into the benchmark folder with the code of
``vnngen/_portable.py`` inlined above it, so the exporter and the folder share the code.

What one seed draws (``benchmark.json`` beside this file holds the cells, calibrated by ``python
-m vnngen.submission --calibrate``; ``network/`` the controller):

- ``n_sat`` instances whose answer is **sat**: a cell whose sampled residual bound U is broken
  at a known witness input (confirmed with onnxruntime when calibrated), and a random sub-box of
  the cell's gamma x latent box that contains the witness;
- ``n_unsat`` instances whose answer is **unsat**: a cell, its sampled U, and a random sub-box of
  the region on which the calibration proved U (unsat on a region stays unsat on a sub-box).

A *tiered* ``benchmark.json`` (one with an ``instances`` table, written by ``python -m
vnngen.tiers``) instead lists calibrated instances, each with its verdict, the built-in checker's
seconds and its tier (easy / medium / hard); a seed then draws ``n_sat`` sat and ``n_unsat``
unsat rows without replacement, split over the tiers by the table's ``mix`` shares (largest
remainder; a tier with too few rows passes its share on). A drawn row is written exactly as
calibrated (its region, U and thresholds, re-derived here and compared), so its verdict is the
calibration's: sat rows carry a witness input re-checked here, unsat rows were proved by the
checker with a margin (README.md).

Each instance is a plain chain network ``onnx/NET_K_CELL.onnx`` and a property
``vnnlib/prop_K_CELL.vnnlib`` (``vnngen._portable``: outputs Y_0 = NN(x) - w.(x - lb), Y_1 = -Y_0;
property ``Y_0 >= c0 or Y_1 >= c1``), written twice: ``1.0/`` in VNN-LIB 1.0 and ``2.0/`` in
VNN-LIB 2.0, each with its own ``onnx/``, ``vnnlib/`` and ``instances.csv`` (no header; timeouts
sum to at most 6 hours). Files of an earlier seed are removed first. The same seed gives the same
bytes; another seed other cells and regions. Every sat witness is re-checked here against the
drawn instance's thresholds in float64 (numpy), so a drawn sat instance is sat by construction.
"""
from __future__ import annotations

import json
import os
import sys

import numpy as np
import onnx

from vnngen._portable import (affine_chain, cell_numbers, format_number,  # inline-skip
                              portable_model, vnnlib_text)  # inline-skip

BUDGET_S = 6 * 3600.0
CONFIG = "benchmark.json"
VERSIONS = ("1.0", "2.0")


def _sub_box(rng, outer, inner=None, min_frac: float = 0.3) -> list:
    """A random box inside ``outer`` (rows lo, hi) of at least ``min_frac`` of each width that
    contains the point ``inner`` when given."""
    out = []
    for k, (lo, hi) in enumerate(outer):
        lo, hi = float(lo), float(hi)
        width = (hi - lo) * float(rng.uniform(min_frac, 1.0))
        a, b = lo, hi - width
        if inner is not None:
            p = float(inner[k])
            a, b = max(a, p - width), min(b, p)
        start = float(rng.uniform(a, b)) if b > a else a
        out.append([start, min(start + width, hi)])
    return out


def chain_forward64(layers, x) -> np.ndarray:
    """NN(x), every output, in float64 arithmetic on the file's float32 weights."""
    h = np.asarray(x, dtype=np.float64)
    for la in layers:
        if la[0] == "relu":
            h = np.maximum(h, 0.0)
        else:
            h = la[1].astype(np.float64) @ h + la[2].astype(np.float64)
    return h


def _quotas(n: int, shares: dict, available: dict) -> dict:
    """``n`` split over the tiers by ``shares`` (largest remainder), each at most its
    ``available`` count; what a tier cannot take goes to the others in share order."""
    names = sorted(shares, key=lambda t: (-shares[t], t))
    total = sum(shares[t] for t in names) or 1.0
    raw = {t: n * shares[t] / total for t in names}
    q = {t: int(raw[t]) for t in names}
    for t in sorted(names, key=lambda t: (-(raw[t] - q[t]), names.index(t)))[:n - sum(q.values())]:
        q[t] += 1
    for t in names:
        q[t] = min(q[t], available.get(t, 0))
    left = n - sum(q.values())
    for t in names + sorted(set(available) - set(names)):
        take = min(left, available.get(t, 0) - q.get(t, 0))
        q[t] = q.get(t, 0) + take
        left -= take
    if left:
        raise ValueError(f"benchmark.json has too few calibrated instances ({n} asked)")
    return q


def draw_tiered(config: dict, seed: int) -> list:
    """The seed's instances from a tiered table (see the module docstring)."""
    rng = np.random.default_rng(int(seed))
    cells = {c["id"]: c for c in config["cells"]}
    lat_full = [list(r) for r in zip(config["latent_low"], config["latent_high"])]
    picked = []
    for kind in ("sat", "unsat"):
        rows = [r for r in config["instances"] if r["kind"] == kind]
        tiers = sorted({r["tier"] for r in rows})
        avail = {t: sum(1 for r in rows if r["tier"] == t) for t in tiers}
        q = _quotas(int(config["n_" + kind]), config["mix"][kind], avail)
        for t in sorted(q):
            pool = [r for r in rows if r["tier"] == t]
            for j in sorted(rng.choice(len(pool), size=q[t], replace=False).tolist()):
                picked.append(pool[int(j)])
    out = []
    for k, j in enumerate(rng.permutation(len(picked))):
        r = picked[int(j)]
        cell = dict(cells[r["cell"]], U=r["U"])
        inst = {"k": k, "kind": r["kind"], "tier": r["tier"], "cell": cell, "row": r,
                "latent_box": [list(b) for b in r.get("latent_box", lat_full)],
                "state_box": [list(b) for b in r["state_box"]]}
        if r["kind"] == "sat":
            inst["witness_x"] = r["witness_x"]
        out.append(inst)
    return out


def draw(config: dict, seed: int) -> list:
    """The seed's instances: dicts with kind, cell, state box, latent box (deterministic)."""
    if config.get("instances") is not None:
        return draw_tiered(config, seed)
    rng = np.random.default_rng(int(seed))
    cells = config["cells"]
    sat = [c for c in cells if c.get("witness") is not None]
    unsat = [c for c in cells if c.get("proven_box") is not None]
    if (config["n_sat"] and not sat) or (config["n_unsat"] and not unsat):
        raise ValueError("benchmark.json has no calibrated cells for the asked mix")
    lat_full = list(zip(config["latent_low"], config["latent_high"]))
    kinds = ["sat"] * int(config["n_sat"]) + ["unsat"] * int(config["n_unsat"])
    order = rng.permutation(len(kinds))
    out = []
    for k, j in enumerate(order):
        kind = kinds[int(j)]
        pool = sat if kind == "sat" else unsat
        c = pool[int(rng.integers(len(pool)))]
        if kind == "sat":
            wit = c["witness"]
            lat = _sub_box(rng, lat_full, wit["latent"])
            sta = _sub_box(rng, c["gamma"], wit["state"])
        else:
            lat = _sub_box(rng, lat_full)
            sta = _sub_box(rng, c["proven_box"])
        out.append({"k": k, "kind": kind, "cell": c, "latent_box": lat, "state_box": sta})
    return out


def build_instance(inst: dict, config: dict, layers) -> dict:
    """Numbers, network and the sat re-check of one drawn instance."""
    c = inst["cell"]
    num = cell_numbers(c["slope"], c["intercept"], c["U"], inst["state_box"],
                       inst["latent_box"], config["state_scale"])
    row = inst.get("row")
    if row is not None and (num["c0"] != row["c0"] or num["c1"] != row["c1"]):
        raise ValueError(f"instance {inst['k']} ({c['id']}) is not the calibrated one "
                         "(thresholds differ); recalibrate")
    if inst["kind"] == "sat":
        if "witness_x" in inst:
            x = np.asarray(inst["witness_x"], np.float64)
        else:
            wit = c["witness"]
            scale = np.asarray(config["state_scale"], dtype=np.float64)
            x = np.concatenate([np.asarray(wit["latent"], np.float64),
                                np.asarray(wit["state"], np.float64) / scale])
        x = x.astype(np.float32).astype(np.float64)
        box = np.asarray(num["box"])
        x = np.clip(x, box[:, 0], box[:, 1])
        many = isinstance(num["c0"], list)            # one threshold pair per output
        rows = zip(num["w32"], num["c0"], num["c1"]) if many else \
            [(num["w32"], num["c0"], num["c1"])]
        nn = chain_forward64(layers, x)
        slack = -np.inf
        for j, (w, c0, c1) in enumerate(rows):
            y0 = float(nn[j]) - float(np.dot(np.asarray(w), x - np.asarray(num["lb32"])))
            slack = max(slack, y0 - c0, -y0 - c1)
        if not slack > 1e-4:
            raise ValueError(f"witness of {c['id']} does not break the drawn instance "
                             f"(slack {slack:.3g}); recalibrate")
        num["witness_x"] = x.tolist()
    return num


def _clear(folder: str) -> None:
    """Remove the generated files of an earlier seed (only .onnx / .vnnlib / instances.csv)."""
    for sub, ext in (("onnx", ".onnx"), ("vnnlib", ".vnnlib")):
        d = os.path.join(folder, sub)
        if os.path.isdir(d):
            for name in os.listdir(d):
                if name.endswith(ext):
                    os.remove(os.path.join(d, name))
        else:
            os.makedirs(d)


def _write(path: str, data: bytes) -> None:
    tmp = path + ".tmp"
    with open(tmp, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def generate(folder: str, seed: int) -> list:
    """Write 1.0/ and 2.0/ for ``seed``; returns the drawn instances with their file names."""
    with open(os.path.join(folder, CONFIG), encoding="utf-8") as fh:
        config = json.load(fh)
    model = onnx.load(os.path.join(folder, config["network"]))
    layers = affine_chain(model)
    stem = config["name"]
    timeout = float(config["timeout_s"])
    insts = draw(config, seed)
    if timeout * len(insts) > BUDGET_S:
        raise ValueError(f"{len(insts)} x {timeout:g} s exceeds the 6 h budget")
    for v in VERSIONS:
        _clear(os.path.join(folder, v))
    rows = []
    for inst in insts:
        c, k = inst["cell"], inst["k"]
        num = build_instance(inst, config, layers)
        many = isinstance(num["c0"], list)
        pair = ("Y_2j = NN_j(x) - w_j.(x - lb), Y_2j+1 = -Y_2j for each output j" if many else
                "Y_0 = NN(x) - w.(x - lb), Y_1 = -Y_0")
        net = portable_model(layers, num["lb32"], num["w32"], doc=f"{stem} instance {k}: {pair}")
        onnx_rel = f"onnx/{stem}_{k:03d}_{c['id']}.onnx"
        prop_rel = f"vnnlib/prop_{k:03d}_{c['id']}.vnnlib"
        tier = f" ({inst['tier']} for the built-in checker)" if "tier" in inst else ""
        notes = [f"{stem} instance {k} (seed {seed}): {c['id']}, expected {inst['kind']}{tier}",
                 "state box " + ", ".join(f"[{format_number(a)}, {format_number(b)}]"
                                          for a, b in inst["state_box"]),
                 f"model: phi = a.s + b + u, a = {c['slope']}, b = {c['intercept']!r}, "
                 f"u in {c['U']}" + (" (one row per output j)" if many else ""),
                 ("sat = the model is unsound on the region: NN_j(x) - a_j.s - b_j leaves U_j "
                  "for some output j; " if many else
                  "sat = the model is unsound on the region: NN(x) - a.s - b leaves U; ")
                 + pair + " (see README.md)"]
        data = net.SerializeToString()
        for v in VERSIONS:
            _write(os.path.join(folder, v, onnx_rel), data)
            text = vnnlib_text(num["box"], num["c0"], num["c1"], notes, v)
            _write(os.path.join(folder, v, prop_rel), text.encode("utf-8"))
        rows.append((onnx_rel, prop_rel, timeout))
        inst.update(onnx=onnx_rel, vnnlib=prop_rel, numbers=num)
    body = "".join(f"{a},{b},{t:g}\n" for a, b, t in rows).encode("utf-8")
    for v in VERSIONS:
        _write(os.path.join(folder, v, "instances.csv"), body)
    return insts


def main(argv=None) -> int:
    """Entry point: ``python generate_properties.py SEED``."""
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1 or not args[0].isdigit():
        print("usage: python generate_properties.py SEED   (SEED: an integer >= 0)",
              file=sys.stderr)
        return 2
    folder = os.path.dirname(os.path.abspath(__file__))
    insts = generate(folder, int(args[0]))
    n_sat = sum(1 for i in insts if i["kind"] == "sat")
    print(f"{folder}: {len(insts)} instances ({n_sat} sat, {len(insts) - n_sat} unsat by "
          f"construction) in 1.0/ and 2.0/")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""An independent check of a recorded set chain: the network loop simulated densely with
onnxruntime must stay in the chain's sets, and the network must conform to every proven U.

Used by the tests (and by hand on a finished run) to try to break a ``proven``: it reads only
the chain's file and the ONNX network, none of the chain's code. Three checks:

* **sets**: from random starts and every corner of the initial box, the loop (controller
  continuous: the network on every RK4 stage; held: read at each period) is integrated at a
  step of ``h``; at every sample time the state must lie in a time-interval box of some proven
  link that covers that time (any piece: the pieces cover the initial box);
* **regions**: during a continuous link the state must lie in that link's γ (a held link's
  γ is its start set's box: the state at the sample instant), and so must every recorded
  time-interval box of a continuous link (the model is proven on γ only);
* **models**: at random points of every link's γ the network's output minus the link's model
  a·x + b must lie in the proven U (per output).

A positive excess is a soundness bug of the chain (or of the engine under it).
"""
from __future__ import annotations

import itertools
import json
from dataclasses import dataclass

import numpy as np

__all__ = ["AuditResult", "audit_chain", "read_links"]


@dataclass
class AuditResult:
    """The largest excess of each check (<= 0: inside) and what was checked."""

    points: int
    set_excess: float
    region_excess: float
    model_excess: float
    links: int
    t_checked: float = 0.0      # the sets are checked on [0, t_checked]: every piece proven

    @property
    def ok(self) -> bool:
        """Every check inside (1e-9: float noise of the simulation's own arithmetic)."""
        return max(self.set_excess, self.region_excess, self.model_excess) <= 1e-9


def read_links(path: str) -> tuple[dict, list[dict], float]:
    """(header, the proven links' records, the time up to which every piece is proven) of a
    chain file. The pieces are "0".."k-1" and the children its splits name; a piece never
    split is a leaf, proven up to the end of its last proven link (or the time it was made)."""
    with open(path, encoding="utf-8") as f:
        rows = [json.loads(line) for line in f.read().split("\n") if line.strip()]
    links = [e for e in rows[1:] if e["kind"] == "link" and e["link"]["ok"]
             and e["property_ok"]]
    reached = {str(i): 0.0 for i in range(rows[0]["initial_pieces"])}
    for e in rows[1:]:
        if e["kind"] == "split":
            del reached[e["piece"]]
            for c in e["children"]:
                reached[c] = float(eval_fraction(e["t0"]))
    for e in links:
        if e["piece"] in reached:
            reached[e["piece"]] = max(reached[e["piece"]], float(eval_fraction(e["t1"])))
    return rows[0], links, min(reached.values()) if reached else 0.0


def _box_excess(x: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Per point, the smallest over boxes of how far it is outside (<= 0: in one of them);
    x (N, n), boxes (K, n, 2)."""
    out = np.maximum(boxes[None, :, :, 0] - x[:, None, :], x[:, None, :] - boxes[None, :, :, 1])
    return out.max(axis=2).min(axis=1)


def audit_chain(system, network_path: str, path: str, n_starts: int = 64, h: float = 0.002,
                n_model_points: int = 200, seed: int = 1) -> AuditResult:
    """The three checks of the module docstring on the chain recorded at ``path``."""
    from reach.graph.falsify import simulate_loop
    from reach.results.property import controller_for
    header, links, t_covered = read_links(path)
    period = header["period_s"]
    ctl = controller_for(system, network_path)
    rng = np.random.default_rng(seed)
    box = np.asarray(system.time_property.initial_box, dtype=float)
    n = box.shape[0]
    corners = np.array(list(itertools.product(*box)))
    starts = np.concatenate([corners, box[:, 0] + rng.random((n_starts, n)) * (box[:, 1]
                                                                              - box[:, 0])])
    t_end = t_covered          # after it some piece has no proven set: nothing to check
    if t_end <= 0:
        return AuditResult(0, -np.inf, -np.inf, -np.inf, len(links), 0.0)
    steps = max(1, round(t_end / h))
    h = t_end / steps
    if period is not None:
        per = max(1, round(period / h))
        h = period / per
        steps = round(t_end / h)
        t_end = steps * h
    dist = system.contract.disturbance_bounds
    d = None if not dist else np.array(dist)[:, 0] + rng.random((len(starts), len(dist))) * \
        (np.array(dist)[:, 1] - np.array(dist)[:, 0])
    traj = simulate_loop(system.plant, ctl, starts, t_end, h, period, d)   # (steps+1, N, n)
    times = np.arange(steps + 1) * h
    set_ex = region_ex = -np.inf
    for i, t in enumerate(times):
        cover = []
        regions = []
        for e in links:
            t0, t1 = float(eval_fraction(e["t0"])), float(eval_fraction(e["t1"]))
            if not (t0 - 1e-9 <= t <= t1 + 1e-9):
                continue
            rec = e["link"]
            r = rec["step_s"]
            bx = np.asarray(rec["interval_boxes"], dtype=float)
            j = (t - t0) / r
            for jj in {int(np.floor(j - 1e-7)), int(np.floor(j + 1e-7))}:
                if 0 <= jj < len(bx):
                    cover.append(bx[jj])
            if period is None or abs(t - t0) <= 1e-9:
                regions.append(np.asarray(rec["gamma"], dtype=float))
        if cover:
            set_ex = max(set_ex, float(_box_excess(traj[i], np.stack(cover)).max()))
        if regions:
            region_ex = max(region_ex, float(_box_excess(traj[i], np.stack(regions)).max()))
    model_ex = -np.inf
    m = system.contract.n_outputs
    for e in links:
        rec = e["link"]
        g = np.asarray(rec["gamma"], dtype=float)
        if period is None:
            bx = np.asarray(rec["interval_boxes"], dtype=float)
            region_ex = max(region_ex, float(np.max(np.maximum(g[None, :, 0] - bx[:, :, 0],
                                                               bx[:, :, 1] - g[None, :, 1]))))
        pts = g[:, 0] + rng.random((n_model_points, n)) * (g[:, 1] - g[:, 0])
        pts = np.concatenate([pts, np.array(list(itertools.product(*g)))])
        y = np.asarray(ctl(pts), dtype=float).reshape(len(pts), m)
        a = np.asarray(rec["slope"], dtype=float).reshape(m, n)
        b = np.asarray(rec["intercept"], dtype=float).reshape(m)
        u = np.asarray(rec["proven_U"], dtype=float).reshape(m, 2)
        res = y - (pts @ a.T + b)
        model_ex = max(model_ex, float(np.max(np.maximum(u[:, 0] - res, res - u[:, 1]))))
    return AuditResult(len(starts), set_ex, region_ex, model_ex, len(links), t_end)


def eval_fraction(text: str):
    """A recorded time ("p/q" or a number) as a Fraction."""
    from fractions import Fraction
    return Fraction(text)

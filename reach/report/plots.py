"""PNG figures of a run, as in the paper: `reach plot RUN --out DIR`.

* ``p1_map.png``: P1 -- safe cells white, the rest black, p [m] on the x axis, θ [deg] on y,
  lowest values bottom-left (the right way up).
* ``p2_snapshots.png``: P2 -- the reachable cells every 5 s of the 30 s horizon (at f Hz, one
  snapshot every 5·f control periods), and the number of cells over time.
* ``p1_certified_vs_sampled_<run>.png`` (``reach report``, runs with verified fields): P1 on the
  verified graph beside P1 with the sampled U.
* ``cell_<k>.png``: one cell. ∞ Hz: the reach sets over the 1 s step recomputed with
  ``reach_step`` from the stored model (a box per 0.01 s time interval, coloured by time, and
  the final zonotope), γ, the cell, and network-in-the-loop simulations from the cell drawn on
  top, as in the paper's figures; the verified U where ``reach verify`` proved it, else the
  sampled U (then the title says it is not a proof). Fixed frequency: the cell, the hull of the
  period's states, the successor cells, and sampled start and end points (control read once
  and held).
* ``linear_models.png``: the network at cell centres (mean over random latents) next to the fitted
  models a·s + b at the same points (∞ Hz) or the held-control midpoints (fixed frequency), and
  the width of U / of the control interval.
* ``sampled_data.png`` (runs certified with ``--max-period``): certified P1/P2 against the
  largest sampling period (:mod:`reach.report.sampled_data_plot`).
* ``control_bounds.png`` (fixed frequency with sound control bounds only): the width of each
  cell's sound interval, its excess over the network range the branch and bound saw (the price
  of soundness at the run's budget), and the excess histogram with the tolerance marked.

Front end (reads the store, writes files; atomic: temp file then ``os.replace``). Nothing here
is a soundness step: the figures only show what the store holds and what simulation gives.
"""
from __future__ import annotations

import math
import os

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.patches import Rectangle  # noqa: E402

from reach.graph.cell_graph import safe_region  # noqa: E402
from reach.base.cells import cell_name, cell_number
from checker.errors import InputError  # noqa: E402
from reach.report.table import LoadedRun, p2_sets, run_row  # noqa: E402

__all__ = ["make_figures", "p1_map", "p1_certified_vs_sampled", "p2_snapshots", "cell_figure",
           "cell_reach_sets", "linear_models_figure",
           "control_bounds_figure", "control_bound_excess", "default_cell"]

_DPI = 110


def _axes_labels(ax, run: LoadedRun) -> None:
    """p on x, θ on y, with units; limits = the grid."""
    s = run.system.states
    ax.set_xlabel(f"{s[0].name} (crosstrack error) [{s[0].unit}]" if s[0].name == "p"
                  else f"{s[0].name} [{s[0].unit}]")
    ax.set_ylabel("θ (heading error) [deg]" if s[1].name == "theta"
                  else f"{s[1].name} [{s[1].unit}]")
    ax.set_xlim(s[0].low, s[0].high)
    ax.set_ylim(s[1].low, s[1].high)


def _image(mask_or_values: np.ndarray, run: LoadedRun) -> np.ndarray:
    """Per-cell values (n_cells,) as an image [θ index, p index] for origin='lower'."""
    shape = run.system.grid.shape
    return np.asarray(mask_or_values).reshape(shape).T


def _extent(run: LoadedRun) -> list[float]:
    s = run.system.states
    return [s[0].low, s[0].high, s[1].low, s[1].high]


def _save(fig, path: str) -> str:
    """Write a figure atomically."""
    tmp = path + ".tmp.png"
    fig.savefig(tmp, dpi=_DPI, bbox_inches="tight")
    plt.close(fig)
    os.replace(tmp, path)
    return path


def _title(run: LoadedRun) -> str:
    r = run_row(run)
    g = "x".join(map(str, run.system.grid.shape))
    return f"{r.label}, {g} grid" + (f", control bounds {r.control_bounds}"
                                     if r.control_bounds != "-" else "")


def p1_map(run: LoadedRun, path: str) -> str:
    """P1 map: safe cells white, the rest black."""
    p1 = safe_region(run.graph)
    fig, ax = plt.subplots(figsize=(6.4, 5.2))
    ax.imshow(_image(p1.safe_mask.astype(float), run), origin="lower", extent=_extent(run),
              cmap="gray", vmin=0, vmax=1, aspect="auto", interpolation="nearest")
    _axes_labels(ax, run)
    ax.set_title(f"P1: safe cells (white) = {p1.percent:.1f} % of {p1.total}\n{_title(run)}",
                 fontsize=10)
    return _save(fig, path)


def p1_certified_vs_sampled(verified: LoadedRun, sampled: LoadedRun, path: str) -> str:
    """P1 on the verified graph (left) beside P1 with the sampled U (right), same axes."""
    fig, axes = plt.subplots(1, 2, figsize=(12.0, 5.0), sharey=True)
    for ax, run, name in ((axes[0], verified, "verified U (certified)"),
                          (axes[1], sampled, "sampled U (unsound, for comparison)")):
        p1 = safe_region(run.graph)
        ax.imshow(_image(p1.safe_mask.astype(float), run), origin="lower", extent=_extent(run),
                  cmap="gray", vmin=0, vmax=1, aspect="auto", interpolation="nearest")
        _axes_labels(ax, run)
        ax.set_title(f"P1 with {name}: {p1.percent:.1f} % safe ({p1.safe} of {p1.total})",
                     fontsize=10)
    axes[1].set_ylabel("")
    g = "x".join(map(str, sampled.system.grid.shape))
    fig.suptitle(f"safe cells (white): certified beside sampled  --  {sampled.path}, {g} grid",
                 fontsize=11)
    fig.tight_layout()
    return _save(fig, path)


def p2_snapshots(run: LoadedRun, path: str, every_s: float = 5.0) -> str:
    """P2: reachable cells every ``every_s`` seconds, and the count over time."""
    sets = p2_sets(run)
    period = 1.0 if math.isinf(run.hz) else 1.0 / run.hz
    horizon = run.graph_options.p2_steps * period
    times = np.arange(0.0, horizon + 1e-9, every_s)
    fig, axes = plt.subplots(2, 4, figsize=(14, 6.6), sharex=False, sharey=False)
    box = np.asarray(run.graph_options.p2_initial_box)
    for ax, t in zip(axes.ravel(), times):
        step = min(int(round(t / period)), len(sets) - 1)
        ax.imshow(_image(sets[step].astype(float), run), origin="lower", extent=_extent(run),
                  cmap="Blues", vmin=0, vmax=1.4, aspect="auto", interpolation="nearest")
        ax.add_patch(Rectangle((box[0, 0], box[1, 0]), box[0, 1] - box[0, 0],
                               box[1, 1] - box[1, 0], fill=False, ec="red", ls="--", lw=1))
        _axes_labels(ax, run)
        fixed = " (fixpoint)" if step == len(sets) - 1 and step < int(round(t / period)) else ""
        ax.set_title(f"t = {t:g} s: {int(sets[step].sum())} cells{fixed}", fontsize=9)
    ax = axes.ravel()[-1]
    counts = [int(s.sum()) for s in sets]
    ax.plot(np.arange(len(counts)) * period, counts, "-", color="tab:blue")
    ax.set_xlabel("time [s]")
    ax.set_ylabel("reachable cells")
    ax.set_title("P2 cells over time" + (" (converged)" if len(sets) - 1 <
                                         run.graph_options.p2_steps else ""), fontsize=9)
    ax.grid(alpha=0.3)
    for extra in axes.ravel()[len(times):-1]:
        extra.axis("off")
    fig.suptitle(f"P2: cells reachable from the initial set (red dashed)  --  {_title(run)}",
                 fontsize=11)
    fig.tight_layout()
    return _save(fig, path)


def default_cell(run: LoadedRun) -> int:
    """A computed cell near the middle of the grid (the first stored one otherwise)."""
    grid = run.system.grid
    mid = grid.flat_of(tuple(n // 2 for n in grid.shape))
    ids = {cell_number(m["id"]) for m in run.models}
    if mid in ids or not ids:
        return mid
    return min(ids, key=lambda k: abs(k - mid))


def _network(run: LoadedRun, network: str | None):
    """The run's network evaluator (its recorded path, or ``network``)."""
    from reach.engine.abstraction.network_eval import NetworkEvaluator
    from reach.systems.inputs import load_controller

    path = network or run.meta.get("network", "")
    if not path or not os.path.exists(path):
        raise InputError("the run's network file is not here", file=path or "(none recorded)",
                         fix="pass --network PATH of the run's controller")
    return NetworkEvaluator(load_controller(path, run.system))


def _simulate_cell(run: LoadedRun, ev, box: np.ndarray, n: int, seed: int):
    """Start and end points from ``box``: ∞ Hz network in the loop; f Hz read once and held."""
    from reach.engine.abstraction.samples import start_states
    from reach.engine.abstraction.simulate import simulate
    from reach.base.options import PipelineOptions

    rng = np.random.default_rng(seed)
    if math.isinf(run.hz):
        res = simulate(run.system, ev, box[None], PipelineOptions(n_sims=n), [rng])
        return res.start[0], res.end[0]
    c = run.system.contract
    x0 = start_states(box, n, rng)
    z = rng.uniform(c.latent_low, c.latent_high, size=(n, c.n_latent))
    phi = ev(c.network_input(x0, z))
    x, steps = x0.copy(), 50
    h = (1.0 / run.hz) / steps
    f = run.system.plant.f
    for _ in range(steps):            # RK4 with the held control
        k1 = f(x, phi)
        k2 = f(x + 0.5 * h * k1, phi)
        k3 = f(x + 0.5 * h * k2, phi)
        k4 = f(x + h * k3, phi)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x0, x


def _trajectories(run: LoadedRun, ev, box: np.ndarray, n: int, seed: int, horizon_s: float,
                  dt: float = 0.01) -> np.ndarray:
    """Network-in-the-loop paths from ``box`` (n, T+1, d): RK4 with step ``dt``, fresh random
    latents at every stage (as ``reach.engine.abstraction.simulate`` and the paper's sim_cell.py)."""
    from reach.engine.abstraction.samples import start_states

    rng = np.random.default_rng(seed)
    c, f = run.system.contract, run.system.plant.f
    lo, hi = np.asarray(c.latent_low), np.asarray(c.latent_high)

    def rhs(x: np.ndarray) -> np.ndarray:
        z = rng.uniform(lo, hi, size=(len(x), len(lo)))
        return f(x, ev(c.network_input(x, z)))

    steps = max(1, int(round(horizon_s / dt)))
    h = horizon_s / steps
    x = start_states(box, n, rng)
    path = [x]
    for _ in range(steps):
        k1 = rhs(x)
        k2 = rhs(x + 0.5 * h * k1)
        k3 = rhs(x + 0.5 * h * k2)
        k4 = rhs(x + h * k3)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        path.append(x)
    return np.stack(path, axis=1)


def _zonotope_polygon(center: np.ndarray, generators: np.ndarray) -> np.ndarray:
    """Vertices (m, 2), in order, of the zonotope projected on the first two states."""
    c = np.asarray(center, dtype=float)[:2]
    g = np.asarray(generators, dtype=float)[:2]
    g = g[:, np.linalg.norm(g, axis=0) > 0]
    if g.shape[1] == 0:
        return c[None]
    g = np.where((g[1] < 0) | ((g[1] == 0) & (g[0] < 0)), -g, g)     # upper half-plane
    g = g[:, np.argsort(np.arctan2(g[1], g[0]))]
    first = c - g.sum(axis=1) + 2 * np.cumsum(g, axis=1).T          # lower chain
    return np.concatenate([(c - g.sum(axis=1))[None], first, (2 * c - first)[:-1]])


def cell_reach_sets(run: LoadedRun, model: dict):
    """The stored cell's one-step reach sets, recomputed: (result, U, γ, which U).

    ``reach_step`` on the stored linear model over the run's step (1 s) with the run's reach
    options and γ as region, the U being the verified one where ``reach verify`` proved it
    (status verified), else the stored sampled U. The same call the pipeline makes, so the
    boxes are the sound sets of the abstract loop ẋ = f(x, a·x + b + u), u(t) ∈ U."""
    from reach.base.reach_options import ReachOptions
    from reach.engine.reach_step.reachability import reach_step
    from reach.systems.linear_controller import LinearControllerModel

    verified = model.get("verified_status") == "verified" and model.get("verified_U")
    u = model["verified_U"] if verified else model["U"]
    gamma = np.asarray((model.get("verified_gamma") if verified else None) or model["gamma"],
                       dtype=float)
    opts = ReachOptions(**(run.meta.get("reach_options") or {}))
    lin = LinearControllerModel(slope=np.asarray(model["slope"], dtype=float),
                                intercept=float(model["intercept"]),
                                residual_bounds=(float(u[0]), float(u[1])))
    rr = reach_step(run.system.plant, lin, np.asarray(model["box"], dtype=float),
                    run.system.step_s, opts, region=gamma)
    return rr, u, gamma, "verified U" if verified else "sampled U (unsound)"


def _rect(ax, b: np.ndarray, **kw) -> None:
    ax.add_patch(Rectangle((b[0, 0], b[1, 0]), b[0, 1] - b[0, 0], b[1, 1] - b[1, 0], **kw))


def cell_figure(run: LoadedRun, k: int, path: str, network: str | None = None,
                n_sims: int = 300, seed: int = 0) -> str:
    """One cell: at ∞ Hz its sound reach sets over the step inside γ with simulations on top;
    at fixed frequency its box, the period's hull, successors and sampled end points."""
    model = next((m for m in run.models if m["id"] == cell_name(k)), None)
    if model is None:
        raise InputError(f"{cell_name(k)} is not in this run", file=run.path,
                         fix="pick a computed cell (see `reach summary RUN`)")
    ev = _network(run, network)
    if math.isinf(run.hz):
        return _cell_reach_figure(run, model, ev, path, min(n_sims, 60), seed)
    box = np.asarray(model["box"])
    start, end = _simulate_cell(run, ev, box, n_sims, seed)
    fig, ax = plt.subplots(figsize=(7.0, 5.6))
    grid = run.system.grid
    for s in model["successors"]:
        _rect(ax, grid.box(cell_number(s)), fc="0.88", ec="0.6", lw=0.5)
    g = np.asarray(model["gamma"])
    _rect(ax, g, fill=False, ec="tab:blue", ls="--", lw=1.5,
          label="hull of the period's reach sets")
    _rect(ax, box, fill=False, ec="black", lw=1.5, label="cell")
    ax.plot(start[:, 0], start[:, 1], ".", color="tab:green", ms=3, label="start points")
    ax.plot(end[:, 0], end[:, 1], "x", color="tab:red", ms=3, label="end points")
    ax.plot([], [], "s", color="0.88", mec="0.6", label=f"successor cells "
            f"({len(model['successors'])})")
    _limits(ax, np.concatenate([start, end, g.T, box.T]))
    _cell_axes(ax, run)
    ax.set_title(f"{cell_name(k)} {tuple(model['index'])}: {n_sims} simulations over one period "
                 f"(1/{run.hz:g} s); φ held in [{model['control_bounds'][0]:.3g}, "
                 f"{model['control_bounds'][1]:.3g}] deg\n{_title(run)}", fontsize=9)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _save(fig, path)


def _limits(ax, pts: np.ndarray) -> None:
    pad = 0.15 * (pts.max(axis=0) - pts.min(axis=0)) + 1e-9
    lo, hi = pts.min(axis=0) - pad, pts.max(axis=0) + pad
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])


def _cell_axes(ax, run: LoadedRun) -> None:
    s = run.system.states
    ax.set_xlabel(f"p (crosstrack error) [{s[0].unit}]")
    ax.set_ylabel(f"θ (heading error) [{s[1].unit}]")


def _cell_reach_figure(run: LoadedRun, model: dict, ev, path: str, n_sims: int,
                       seed: int) -> str:
    """∞ Hz cell: time-interval boxes coloured by time, the final set, γ, the cell, and
    network-in-the-loop paths from the cell over the same step (the paper's cell figures)."""
    rr, u, gamma, which = cell_reach_sets(run, model)
    box = np.asarray(model["box"], dtype=float)
    paths = _trajectories(run, ev, box, n_sims, seed, run.system.step_s)
    fig, ax = plt.subplots(figsize=(7.6, 5.6))
    boxes = np.asarray(rr.interval_boxes, dtype=float)
    cmap = plt.get_cmap("viridis")
    horizon = rr.step_s * max(1, rr.n_steps)
    for i, b in enumerate(boxes):
        _rect(ax, b, fc=cmap(i * rr.step_s / horizon), ec="none", alpha=0.35)
    if rr.final_set is not None:
        poly = _zonotope_polygon(rr.final_set.center, rr.final_set.generators)
        ax.fill(poly[:, 0], poly[:, 1], fc="tab:orange", ec="darkorange", alpha=0.6, lw=1,
                label=f"final set at t = {horizon:g} s")
    _rect(ax, gamma, fill=False, ec="tab:blue", ls="--", lw=1.6, label="γ (model's region)")
    _rect(ax, box, fill=False, ec="black", lw=1.5, label="cell")
    for p in paths:
        ax.plot(p[:, 0], p[:, 1], "-", color="0.15", lw=0.5, alpha=0.55)
    ax.plot(paths[:, -1, 0], paths[:, -1, 1], ".", color="crimson", ms=3,
            label=f"simulation end points ({len(paths)})")
    ax.plot([], [], "-", color="0.15", lw=0.8, label="network-in-the-loop simulations")
    ax.plot([], [], "s", color=cmap(0.5), alpha=0.5,
            label=f"reach sets of [t, t + {rr.step_s:g} s]")
    sm = plt.cm.ScalarMappable(cmap=cmap, norm=plt.Normalize(0.0, horizon))
    fig.colorbar(sm, ax=ax, pad=0.02, fraction=0.04).set_label("time of the reach set [s]")
    pts = [gamma.T, box.T, paths.reshape(-1, paths.shape[-1])[:, :2]]
    _limits(ax, np.concatenate(pts))
    _cell_axes(ax, run)
    status = "" if rr.ok else f"; reach step {rr.status.value}: {rr.message}"
    what = (f"sound reach sets with verified U = [{u[0]:.3g}, {u[1]:.3g}] deg"
            if which == "verified U" else f"reach sets with sampled U = [{u[0]:.3g}, "
            f"{u[1]:.3g}] deg (not a proof: U unverified)")
    grid = "x".join(map(str, run.system.grid.shape))
    ax.set_title(f"{model['id']} {tuple(model['index'])} over {horizon:g} s: {what}{status}"
                 f"\n∞ Hz run {run.path}, {grid} grid", fontsize=9)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.12, 1.0))
    return _save(fig, path)


def linear_models_figure(run: LoadedRun, path: str, network: str | None = None,
                         n_latent: int = 16, seed: int = 0) -> str:
    """Network at cell centres vs the stored per-cell models, and the width of U."""
    ev = _network(run, network)
    grid, c = run.system.grid, run.system.contract
    rng = np.random.default_rng(seed)
    centres = np.array([grid.box(k).mean(axis=1) for k in range(grid.n_cells)])
    rep = np.repeat(centres, n_latent, axis=0)
    z = rng.uniform(c.latent_low, c.latent_high, size=(rep.shape[0], c.n_latent))
    net = ev(c.network_input(rep, z)).reshape(grid.n_cells, n_latent).mean(axis=1)
    model_val = np.full(grid.n_cells, np.nan)
    width = np.full(grid.n_cells, np.nan)
    for m in run.models:
        k = cell_number(m["id"])
        model_val[k] = float(np.dot(m["slope"], centres[k]) + m["intercept"])
        u = m["verified_U"] if run.verified and m.get("verified_U") else m["U"]
        width[k] = u[1] - u[0]
    vmin, vmax = np.nanpercentile(np.concatenate([net, model_val]), [1, 99])
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    what = ("fitted model a·s + b at cell centres" if math.isinf(run.hz)
            else "held-control midpoint at cell centres")
    wname = ("width of verified U [deg]" if run.verified else "width of U [deg]") \
        if math.isinf(run.hz) else "width of [φ_min, φ_max] [deg]"
    for ax, vals, title, cm, lim in (
            (axes[0], net, f"network φ at cell centres (mean of {n_latent} latent samples)",
             "coolwarm", (vmin, vmax)),
            (axes[1], model_val, what, "coolwarm", (vmin, vmax)),
            (axes[2], width, wname, "viridis", (None, None))):
        im = ax.imshow(_image(vals, run), origin="lower", extent=_extent(run), cmap=cm,
                       vmin=lim[0], vmax=lim[1], aspect="auto", interpolation="nearest")
        _axes_labels(ax, run)
        ax.set_title(title, fontsize=9)
        fig.colorbar(im, ax=ax, label="deg")
    fig.suptitle(f"controller models over the state space  --  {_title(run)}", fontsize=11)
    fig.tight_layout()
    return _save(fig, path)


def control_bound_excess(run: LoadedRun) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """Per cell (NaN where not stored): sound width, excess over the seen range, converged.

    The excess is (φ_max − best seen max) + (best seen min − φ_min): how much wider the sound
    interval is than the network values the branch and bound found inside the cell. None when
    the run has no sound control bounds."""
    sound = [m for m in run.models if m.get("control_bounds") is not None
             and m.get("control_bounds_sound")]
    if not sound:
        return None
    n = run.system.grid.n_cells
    width, excess, conv = np.full(n, np.nan), np.full(n, np.nan), np.full(n, np.nan)
    for m in sound:
        k = cell_number(m["id"])
        lo, hi = m["control_bounds"]
        s_lo, s_hi = m.get("control_bounds_sampled") or (lo, hi)
        width[k] = hi - lo
        excess[k] = (hi - s_hi) + (s_lo - lo)
        conv[k] = float(bool(m.get("control_bounds_converged")))
    return width, excess, conv


def control_bounds_figure(run: LoadedRun, path: str) -> str | None:
    """Sound control-interval width and excess maps, excess histogram; None if not sound."""
    got = control_bound_excess(run)
    if got is None:
        return None
    width, excess, conv = got
    tol = float(run.meta.get("options", {}).get("control_bounds", {}).get("tolerance_deg", 0.05))
    fig, axes = plt.subplots(1, 3, figsize=(16, 4.8))
    for ax, vals, title in ((axes[0], width, "width of the sound [φ_min, φ_max] [deg]"),
                            (axes[1], excess, "excess over the range seen inside the cell [deg]")):
        hi = float(np.nanpercentile(vals, 99))
        im = ax.imshow(_image(vals, run), origin="lower", extent=_extent(run), cmap="viridis",
                       vmin=0.0, vmax=hi, aspect="auto", interpolation="nearest")
        _axes_labels(ax, run)
        ax.set_title(title + " (colour capped at its 99th pct)", fontsize=9)
        fig.colorbar(im, ax=ax, label="deg")
    ok = excess[~np.isnan(excess)]
    ax = axes[2]
    ax.hist(ok, bins=np.linspace(0.0, max(float(np.percentile(ok, 99.5)), 2.5 * tol), 60),
            color="tab:blue")
    ax.axvline(2 * tol, color="red", ls="--", label=f"2 × tolerance = {2 * tol:g} deg")
    ax.set_xlabel("excess of the sound interval over the seen range [deg]")
    ax.set_ylabel("cells")
    ax.set_yscale("log")
    ax.set_title(f"{ok.size} cells, {100 * np.nanmean(conv):.0f} % converged to the tolerance; "
                 f"mean excess {ok.mean():.2f}, 99th pct {np.percentile(ok, 99):.2f} deg",
                 fontsize=9)
    ax.legend(fontsize=8)
    fig.suptitle(f"sound control bounds  --  {_title(run)}", fontsize=11)
    fig.tight_layout()
    return _save(fig, path)


def make_figures(run: LoadedRun, out_dir: str, cell: int | None = None,
                 network: str | None = None) -> list[str]:
    """All figures of one loaded run or view (``reach.report.run_views``) into ``out_dir``;
    their paths."""
    os.makedirs(out_dir, exist_ok=True)
    k = default_cell(run) if cell is None else cell
    figs = [p1_map(run, os.path.join(out_dir, "p1_map.png")),
            p2_snapshots(run, os.path.join(out_dir, "p2_snapshots.png")),
            cell_figure(run, k, os.path.join(out_dir, f"{cell_name(k)}.png"), network),
            linear_models_figure(run, os.path.join(out_dir, "linear_models.png"), network)]
    bounds = control_bounds_figure(run, os.path.join(out_dir, "control_bounds.png"))
    from reach.report.sampled_data_plot import sampled_data_figure_for_run
    sampled = sampled_data_figure_for_run(run.path, os.path.join(out_dir, "sampled_data.png")) \
        if _has_sampled_data(run) else None
    return figs + [f for f in (bounds, sampled) if f]


def _has_sampled_data(run: LoadedRun) -> bool:
    """Whether the run's store holds sampled-data questions (``reach certify --max-period``)."""
    return bool((getattr(run, "meta", None) or {}).get("sampled_data"))

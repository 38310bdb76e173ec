"""The time-window property of a run as a first-class result: proven, violated or unknown.

Front-end side (reads the store, opens the ONNX file with onnxruntime). For a run of a system
with a ``time_property``:

1. **falsify first** (``falsify_for_run``, called by ``reach run`` before any cell is computed):
   simulate the loop with the ONNX network in it (onnxruntime) from corners, a grid, random and
   locally searched starts (``algorithms.falsify_property``); the result goes into the run's
   metadata (``property_falsification``), a counterexample with its start, instant, value,
   replay at a quarter step and trajectory;
2. **prove** (``property_summary``): forward over the run's cell graph with the sound sets of
   every sub-interval checked against the window (``algorithms.time_property``). Sound sets
   are those of a fixed-frequency run with SOUND control bounds, or of an ∞ Hz run's cells with
   ``verified_status = verified`` (``reach verify --u-from-bounds``); the sampled-U graph of an
   ∞ Hz run is reported beside (``sampled_graph``) and never proves anything.

Answer: ``violated`` when a replayed counterexample exists; ``proven`` when the sound check
holds; ``unknown`` otherwise, with the reason. A proof next to a counterexample would be a
soundness bug and raises :class:`SoundnessViolation`.
"""
from __future__ import annotations

import math

import numpy as np

from reach.graph.falsify import FalsifyOptions, falsify
from reach.graph.time_property import (cell_sets_from_model, check_time_property,
                                            envelope_excess)
from reach.base.cells import cell_number
from checker.errors import InputError, SoundnessViolation
from reach.base.options import options_to_dict
from reach.systems.registry import build_system
from reach.systems.inputs import file_sha256
from reach.store.run_store import RunStore
from reach.systems.closed_loop import ClosedLoopSystem, NetworkContract
from reach.systems.time_property import TimeWindowProperty

__all__ = ["onnx_controller", "falsify_for_run", "property_summary", "format_property"]

META_KEY = "property_falsification"


def onnx_controller(path: str, contract: NetworkContract | None = None):
    """states (N, d) -> output of the ONNX network at ``path``, run by onnxruntime.

    Without ``contract``: the network's first output (N,), the states fed as they are. With it:
    the rows ``contract.network_input`` (latents at the middle of their box), shaped as the file
    wants (``input_shape``), and all ``n_outputs`` outputs (N, m) ((N,) when m = 1). A file whose
    batch size is fixed at 1 (the ARCH-COMP Conv exports) is opened with that one dimension
    made free, in memory: the same graph and weights, run on N rows at once."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.log_severity_level = 3          # the MATLAB exports list initializers as inputs: a warning
    try:
        sess = ort.InferenceSession(_free_batch(path) if contract is not None else path, so,
                                    providers=["CPUExecutionProvider"])
    except Exception as exc:                      # onnxruntime raises its own types
        raise InputError(f"onnxruntime cannot load it ({str(exc).splitlines()[0]})", file=path,
                         fix="give a valid ONNX controller") from None
    name = sess.get_inputs()[0].name
    if contract is None:
        def controller(x: np.ndarray) -> np.ndarray:
            y = sess.run(None, {name: np.asarray(x, dtype=np.float32)})[0]
            return np.asarray(y, dtype=float).reshape(len(x), -1)[:, 0]

        return controller
    mid = 0.5 * (np.asarray(contract.latent_low, dtype=float)
                 + np.asarray(contract.latent_high, dtype=float))
    m = contract.n_outputs

    def controller_m(x: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)
        rows = contract.network_input(x, np.tile(mid, (len(x), 1)))
        y = sess.run(None, {name: contract.onnx_batch(rows).astype(np.float32)})[0]
        y = np.asarray(y, dtype=float).reshape(len(x), -1)[:, :m]
        return y[:, 0] if m == 1 else y

    return controller_m


def _free_batch(path: str) -> bytes | str:
    """The model at ``path`` with a fixed batch dimension of 1 made free (serialized), or the
    path itself when its inputs already take any batch."""
    import onnx

    try:
        model = onnx.load(path)
    except Exception:                   # onnxruntime gives the one-line error on the path
        return path
    init = {i.name for i in model.graph.initializer}
    ios = [v for v in list(model.graph.input) + list(model.graph.output) if v.name not in init]
    fixed = [v for v in ios if v.type.tensor_type.shape.dim
             and v.type.tensor_type.shape.dim[0].HasField("dim_value")
             and v.type.tensor_type.shape.dim[0].dim_value == 1]
    if not fixed:
        return path
    for v in fixed:
        v.type.tensor_type.shape.dim[0].dim_param = "N"
    del model.graph.value_info[:]          # intermediate shapes recorded with batch 1
    return model.SerializeToString()


def _sim_step(period_s: float | None, t_end: float, base: float) -> float:
    """The falsifier's RK4 step: ≤ ``base`` and dividing the period and the horizon."""
    if period_s is None:
        return base
    m = math.ceil(period_s / base - 1e-9)
    h = period_s / m
    if abs(round(t_end / h) * h - t_end) > 1e-9:
        raise InputError(f"the control period {period_s:g} s does not divide the property's "
                         f"horizon {t_end:g} s", where="--hz",
                         fix="pick F with F·horizon a whole number (e.g. --hz 20)")
    return h


def falsify_for_run(system: ClosedLoopSystem, network_path: str, period_s: float | None,
                    options: FalsifyOptions | None = None,
                    run_dir: str | None = None) -> dict | None:
    """Simulate the loop with the ONNX network to find a counterexample; JSON, None if no
    property. ``period_s`` None = the continuous controller. With ``run_dir``, the result that
    folder already stores for the same network, period and options is returned as it is."""
    prop = system.time_property
    if prop is None:
        return None
    options = options or FalsifyOptions(**dict(system.falsify_overrides))
    h = _sim_step(period_s, prop.t_end_s, options.sim_step_s)
    if h != options.sim_step_s:
        options = FalsifyOptions(**{**options_to_dict(options), "sim_step_s": h})
    sha = file_sha256(network_path)   # the falsification is reused only for the same network
    if run_dir is not None:                         # the same search stored by an earlier call
        old = _stored(run_dir)
        if old and old.get("period_s") == period_s and old.get("network_sha256") == sha and \
                old.get("options") == options_to_dict(options):
            return old
    res = falsify(system.plant, controller_for(system, network_path), prop, period_s, options,
                  system.contract.disturbance_bounds)
    return {**res.to_dict(), "period_s": period_s, "options": options_to_dict(options),
            "network_sha256": sha}


def controller_for(system: ClosedLoopSystem, network_path: str):
    """The onnxruntime controller of ``system``'s loop: the network's outputs as its plant takes
    them (a vector of one output, the state fed as it is, for a one-output system without an
    input shape of its own; else through the contract)."""
    c = system.contract
    plain = c.n_outputs == 1 and c.input_shape is None and c.n_latent == 0 and \
        all(v == 1.0 for v in c.state_scale)
    return onnx_controller(network_path, None if plain else c)


def _stored(run_dir: str) -> dict | None:
    """The falsification stored in a run folder, if any."""
    import os
    from reach.store.run_store import STORE_FILE
    if not os.path.exists(os.path.join(run_dir, STORE_FILE)):
        return None
    with RunStore.open(run_dir, read_only=True) as store:
        return store.meta().get(META_KEY)


def record(run_dir: str, falsification: dict | None) -> None:
    """Store the falsifier's result in the run's metadata."""
    if falsification is not None:
        with RunStore.open(run_dir) as store:
            store.set_meta({META_KEY: falsification})


def format_falsification(system: ClosedLoopSystem, f: dict) -> str:
    """One line for ``reach run``."""
    prop = system.time_property
    cex = f["counterexample"]
    if cex:
        i, low, high = _bounds_of(prop, cex.get("state_index"))
        s = system.states[i]
        dist = (f" with disturbance {cex['disturbance']}" if cex.get("disturbance") else "")
        return (f"property {prop.name} ({f['controller']} controller): VIOLATED from start "
                f"{cex['start']}{dist}: {s.name}({cex['time_s']:g} s) = {cex['value']:.6g} "
                f"outside [{low:g}, {high:g}] (replayed at step/4: {cex['replay_value']:.6g})")
    return (f"property {prop.name} ({f['controller']} controller): no counterexample in "
            f"{f['simulations']} simulations (smallest margin {f['best_margin']:.4g} from "
            f"{f['best_start']}); the proof follows")


def _bounds_of(prop, state_index: int | None) -> tuple[int, float, float]:
    """(state, low, high) of the property's bound on ``state_index`` (None: its first)."""
    for c in prop.constraints:
        if state_index is None or c[0] == state_index:
            return c
    raise ValueError(f"property {prop.name} does not bound state {state_index}")


def _mode(meta: dict) -> tuple[str, float, str]:
    """(mode of the sound check, graph step [s], what makes a cell sound) of a run."""
    if meta.get("method") == "fixed-frequency":
        hz = float(meta["hz"])
        if meta.get("control_bounds_mode") != "sound":
            return "fixed-sampled", 1.0 / hz, "sampled control bounds are not sound"
        return "fixed-sound", 1.0 / hz, "sound control bounds"
    return "inf-verified", float("nan"), "verified U"


def property_summary(run_dir: str) -> dict | None:
    """The ``property`` entry of ``reach summary RUN --json`` (None: the system has none)."""
    with RunStore.open(run_dir, read_only=True) as store:
        meta = store.meta()
        system = build_system(meta["system"], tuple(meta["grid"]))
        if system.time_property is None:
            return None
        digest = meta.get("options_hash")
        rows = list(store.cells_with_stats(digest))
    prop = system.time_property
    if meta.get("method") == "set-chain":
        return _chain_summary(run_dir, meta, system)
    mode, step, sound_what = _mode(meta)
    period = step if mode.startswith("fixed") else None
    if mode == "inf-verified":
        step = system.step_s
    fals = meta.get(META_KEY)
    if fals is None or fals.get("period_s") != period or \
            fals.get("network_sha256", meta.get("network_sha256")) != meta.get("network_sha256"):
        fals = falsify_for_run(system, meta["network"], period)
    by_cell = {cell_number(m["id"]): (m, s) for m, s in rows}
    grid = system.grid
    proof_mode = "inf-verified" if mode == "inf-verified" else "fixed-sound"
    rate = getattr(system.plant, "state_rate_bound", None)
    single = isinstance(prop, TimeWindowProperty)
    rate_bound = None if rate is None or not single else \
        (lambda box: rate(prop.state_index, box))
    check = check_time_property(
        prop, grid, step, {k: cell_sets_from_model(m, s, proof_mode)
                           for k, (m, s) in by_cell.items()}, sound_what, rate_bound)
    if mode == "fixed-sampled":
        check.holds = False
        check.reason = "sampled control bounds are not sound (" + check.reason + ")"
    sampled = None
    if mode == "inf-verified":
        sampled = check_time_property(prop, grid, step, {
            k: cell_sets_from_model(m, s, "inf-sampled") for k, (m, s) in by_cell.items()},
            "sampled U: not sound", rate_bound).to_dict()
    cex = fals.get("counterexample")
    if cex and check.holds:
        raise SoundnessViolation(f"{run_dir}: the property is proven from the sound sets, yet "
                                 f"the start {cex['start']} violates it in simulation")
    inside = None
    if cex and not check.blocked and mode != "fixed-sampled":
        # the complete sound sets must contain the counterexample's run (1e-6: far above the
        # RK4 error, far below any set width); outside is a soundness bug, never a result
        excess = envelope_excess(check.envelope, cex["trajectory"], prop.state_index if single
                                 else [i for i, _, _ in prop.constraints])
        if excess > 1e-6:
            raise SoundnessViolation(f"{run_dir}: the counterexample's trajectory leaves the "
                                     f"sound sets by {excess:.3g}")
        inside = True
    answer = "violated" if cex else ("proven" if check.holds else "unknown")
    reason = (f"counterexample from {cex['start']}" if cex else check.reason)
    if answer == "unknown":
        reason += (f"; no counterexample in {fals['simulations']} simulations (smallest "
                   f"margin {fals['best_margin']:.4g} from {fals['best_start']})")
    return {"name": prop.name, "description": prop.description, **prop.to_dict(),
            **({"state": system.states[prop.state_index].name,
                "state_unit": system.states[prop.state_index].unit} if single else
               {"states": [system.states[i].name for i, _, _ in prop.constraints],
                "state_units": [system.states[i].unit for i, _, _ in prop.constraints]}),
            "controller": fals["controller"], "answer": answer, "reason": reason,
            "counterexample": cex, "counterexample_inside_sound_sets": inside,
            "graph_step_s": step, "grid": list(meta["grid"]),
            "falsification": {k: v for k, v in fals.items() if k != "counterexample"},
            "proof": check.to_dict(), "sampled_graph": sampled}


def _chain_summary(run_dir: str, meta: dict, system: ClosedLoopSystem) -> dict:
    """The ``property`` entry of a set-chain run (:mod:`reach.passes.set_chain`): violated by
    the stored replayed counterexample, proven by the chain, else unknown with the reason."""
    prop = system.time_property
    period = None if meta.get("hz") is None else 1.0 / float(meta["hz"])
    fals = meta.get(META_KEY)
    if fals is None or fals.get("period_s") != period or \
            fals.get("network_sha256") != meta.get("network_sha256"):
        fals = falsify_for_run(system, meta["network"], period)
    chain = meta.get("set_chain")
    cex = fals.get("counterexample")
    if cex and chain and chain.get("answer") == "proven":
        raise SoundnessViolation(f"{run_dir}: the set chain proves the property, yet the start "
                                 f"{cex['start']} violates it in simulation")
    if cex:
        answer, reason = "violated", f"counterexample from {cex['start']}"
    elif chain is None:
        answer, reason = "unknown", "no set chain computed yet (run `reach certify RUN`)"
    else:
        answer, reason = chain["answer"], chain["reason"]
    if answer == "unknown":
        reason += (f"; no counterexample in {fals['simulations']} simulations (smallest "
                   f"margin {fals['best_margin']:.4g} from {fals['best_start']})")
    states = [i for i, _, _ in prop.constraints]
    return {"name": prop.name, "description": prop.description, **prop.to_dict(),
            "states": [system.states[i].name for i in states],
            "state_units": [system.states[i].unit for i in states],
            "controller": fals["controller"], "answer": answer, "reason": reason,
            "counterexample": cex, "counterexample_inside_sound_sets": None,
            "method": "set-chain", "graph_step_s": None, "grid": None,
            "falsification": {k: v for k, v in fals.items() if k != "counterexample"},
            "proof": {"reason": reason if chain is None else chain["reason"],
                      **({} if chain is None else {"set_chain": chain})},
            "sampled_graph": None}


def format_property(p: dict) -> list[str]:
    """Human lines of :func:`property_summary` for ``reach summary``."""
    lines = [f"property {p['name']} ({p['controller']} controller): {p['answer'].upper()}",
             f"    {p['description']}"]
    cex = p["counterexample"]
    if cex:
        order = [b[0] for b in p.get("bounds_per_state", [])]
        which = (f"{p['states'][order.index(cex['state_index'])]} = "
                 if "state_index" in cex and cex["state_index"] in order else "value ")
        dist = f", disturbance {cex['disturbance']}" if cex.get("disturbance") else ""
        lines.append(f"    counterexample: start {cex['start']}{dist}, {which}{cex['value']:.6g} "
                     f"at t = {cex['time_s']:g} s (replayed at step/4: "
                     f"{cex['replay_value']:.6g})")
    if p.get("method") == "set-chain":
        ch = p["proof"].get("set_chain") or {}
        lines.append((f"    set chain ({ch['controller']}): " if ch else "    no set chain: ")
                     + p["proof"]["reason"]
                     + (f" [{ch['links']} links, {ch['pieces']} pieces, {ch['seconds']:.0f} s "
                        f"wall, {ch['cpu_seconds']:.0f} s CPU]" if ch else ""))
        return lines
    lines.append(f"    sound graph (step {p['graph_step_s']:g} s): {p['proof']['reason']}"
                 + ("; they contain the counterexample's run"
                    if p.get("counterexample_inside_sound_sets") else ""))
    if p.get("sampled_graph"):
        lines.append(f"    sampled-U graph (not sound): {p['sampled_graph']['reason']}")
    return lines

"""`reach certify --system NAME` for a box property: a chain of proven links from the initial set.

The cell graph wraps every step's reach set into whole cells, which on the 4-D ARCH-COMP systems
either leaves the property box (coarse cells) or explodes the graph (fine ones). This pass
reaches from the initial box itself instead: the box is split into ``split`` parts per state
(the *pieces*), and each piece is carried to the property's horizon by links of
:mod:`reach.engine.chain_link` (continuous controller: links of ``link_s`` with a linear model
proven over a γ that follows the set; held controller: one link per control period, the model
proven over the sampled set's box). Every link's time-interval sets are checked against the
property (a box over a window: every set meeting the window; a target box at an instant: the
set at that instant). A link that cannot be proven (sets leave γ after the bloat growths, a U
undecided, the property not shown on its sets) splits its piece's start set in two along its
longest generator and both halves redo the link, at most ``max_pieces`` pieces in all.

Answer: ``proven`` when every piece reaches the horizon with every link proven and every
property check passed (then every trajectory of the network loop from the initial box lies in
the checked sets: the pieces cover the initial box, each link's sets contain every trajectory
from its start set, chain_link's argument, and a split covers its set); ``unknown`` with the
first reason otherwise (a budget, a failed link at the piece limit). ``violated`` is never
decided here: it is the falsifier's replayed counterexample (:mod:`reach.results.property`),
and a proof beside one is a soundness bug there.

Resumable: every finished link and split is one line of ``RUN/<file>`` (JSON lines, flushed
as written; a torn last line is ignored); a rerun with the same options continues from the
last set of each piece. Each link's random stream is a function of the seed, the piece and the
link number only, so a resumed chain does what an uninterrupted one would.
"""
from __future__ import annotations

import json
import math
import os
import time
import zlib
from dataclasses import dataclass, field, fields
from fractions import Fraction
from typing import Any, Callable

import numpy as np

from checker.errors import InputError
from reach.engine.chain_link import (LinkOptions, LinkResult, continuous_link, held_link,
                                     held_plant, split_zonotope, zonotope_of)
from reach.engine.reach_step.reachability import ReachOptions
from reach.sets.zonotope import Zonotope
from reach.systems.closed_loop import ClosedLoopSystem
from reach.systems.time_property import BoxWindowProperty

__all__ = ["ChainOptions", "ChainResult", "chain_applies", "chain_file", "run_chain",
           "check_link_property", "META_KEY", "default_link_s"]

META_KEY = "set_chain"
_FORMAT = "nncs-set-chain-1"

# the continuous links' length per system (measured: docs/<system>.md); other systems: 0.1 s
_LINK_S = {"tora": 0.1, "unicycle": 0.1, "double_pendulum_less_robust": 0.05,
           "double_pendulum_more_robust": 0.02}
# initial parts per state per system, (continuous, held): one linear model over a continuous
# link's γ must cover the whole tube of its piece (TORA: one piece's U grows to 0.8 wide by
# t = 1 s and its sets blow up by t = 8 s; 16 pieces stay narrow); a held link's model only
# covers the sampled set (TORA held: 1 piece proven, 56 s; 16 pieces 444 s)
_SPLIT = {"tora": (2, 1), "unicycle": (1, 1), "double_pendulum_less_robust": (2, 2),
          "double_pendulum_more_robust": (2, 2)}


def chain_applies(system: ClosedLoopSystem) -> bool:
    """Whether ``reach certify`` proves this system's property with a set chain (a box property
    over a window or at an instant: the n-D ARCH-COMP systems)."""
    return isinstance(system.time_property, BoxWindowProperty)


def default_link_s(system: ClosedLoopSystem) -> float:
    """The continuous links' length of a system."""
    return _LINK_S.get(system.name, 0.1)


@dataclass(frozen=True)
class ChainOptions:
    """The chain's knobs (the links' own in ``link``)."""

    link_s: float | None = None       # continuous links (None: the system's default)
    split: int | None = None          # initial parts per state (None: the system's default)
    max_pieces: int = 256             # pieces in all, splits included
    max_seconds: float = 3600.0       # wall budget of one call
    max_halvings: int = 3             # continuous links as short as link_s / 2^this
    horizon_s: float | None = None    # stop earlier than the property's end (then never proven)
    link: LinkOptions = field(default_factory=LinkOptions)

    def __post_init__(self) -> None:
        if self.link_s is not None and not 0 < self.link_s <= 10:
            raise InputError(f"link_s must be in (0, 10] s, got {self.link_s!r}",
                             where="--link", fix="e.g. --link 0.1")
        if self.split is not None and not (isinstance(self.split, int) and 1 <= self.split <= 8):
            raise InputError(f"split must be an integer in [1, 8], got {self.split!r}",
                             where="--split", fix="e.g. --split 2")
        if not (isinstance(self.max_pieces, int) and self.max_pieces >= 1):
            raise InputError(f"max_pieces must be an integer >= 1, got {self.max_pieces!r}",
                             where="--max-pieces", fix="e.g. --max-pieces 256")

    def to_dict(self) -> dict:
        """Plain JSON."""
        return {**{f.name: getattr(self, f.name) for f in fields(self) if f.name != "link"},
                "link": self.link.to_dict()}


@dataclass
class ChainResult:
    """The chain's answer and what it cost."""

    answer: str                      # "proven" | "unknown"
    reason: str
    controller: str                  # "continuous" | "held every T s"
    links: int = 0
    pieces: int = 0
    splits: int = 0
    min_margin: float = math.inf
    seconds: float = 0.0
    cpu_seconds: float = 0.0
    checker_calls: int = 0
    widest_u: float = 0.0
    file: str = ""

    def to_dict(self) -> dict:
        """Plain JSON (the run's metadata ``set_chain``)."""
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                for k, v in vars(self).items()}


def chain_file(run_dir: str, period_s: float | None) -> str:
    """Where a chain records its links."""
    return os.path.join(run_dir, "chain-continuous.jsonl" if period_s is None
                        else f"chain-held-{period_s:g}s.jsonl")


def _horizon(prop: BoxWindowProperty, link_s: float) -> int:
    """Links to the property's end; the link must divide it (the sets at its instant)."""
    k = round(prop.t_end_s / link_s)
    if k < 1 or abs(Fraction(k) * Fraction(link_s) - Fraction(prop.t_end_s)) > \
            Fraction(1, 10 ** 9) * max(1, prop.t_end_s):
        raise InputError(f"the link {link_s:g} s does not divide the property's horizon "
                         f"{prop.t_end_s:g} s", where="--hz / link",
                         fix="pick a period with horizon/period a whole number")
    return k


def check_link_property(prop: BoxWindowProperty, t0: float, step_s: float,
                        boxes: np.ndarray, final_box: np.ndarray | None, t1: float
                        ) -> tuple[bool, float, str, int | None]:
    """(holds, smallest margin, why not, the state that breaks it) of the property on one
    link's sets.

    ``boxes[j]`` (n, 2) covers t ∈ [t0 + j·step_s, t0 + (j + 1)·step_s], ``final_box`` the
    set at t1 (the link's end). A window [ts, te] with ts < te: every box whose interval meets
    it (widened by 1e-9 s: a box at the window's edge is checked, never skipped). An instant
    (ts = te): the final set when the link ends there, else the boxes whose interval holds it.
    Every constrained state must lie in its bounds (closed)."""
    ts, te = prop.t_start_s, prop.t_end_s
    eps = 1e-9 * max(1.0, te)
    if ts == te and final_box is not None and abs(t1 - te) <= eps:
        picked = final_box[None]
    else:
        j = np.arange(len(boxes))
        lo_t, hi_t = t0 + j * step_s, t0 + (j + 1) * step_s
        picked = boxes[(lo_t <= te + eps) & (hi_t >= ts - eps)]
    if not len(picked):
        return True, math.inf, "", None
    margin = math.inf
    for i, low, high in prop.bounds:
        lo, hi = picked[:, i, 0], picked[:, i, 1]
        m = float(min(np.min(lo - low), np.min(high - hi)))
        margin = min(margin, m)
        if m < 0:
            bad = int(np.argmin(np.minimum(lo - low, high - hi)))
            return False, margin, (f"state {i} in [{lo[bad]:.4g}, {hi[bad]:.4g}], outside "
                                   f"[{low:g}, {high:g}] (link from t = {t0:g} s)"), i
    return True, margin, "", None


def _pieces(box: np.ndarray, split: int) -> list[tuple[str, Zonotope]]:
    """The initial box in ``split`` parts per state, each as a zonotope (ids "0", "1", ...).

    The cut points are computed once and shared by neighbours, so the parts cover the box."""
    n = box.shape[0]
    cuts = [np.linspace(box[i, 0], box[i, 1], split + 1) for i in range(n)]
    for i in range(n):
        cuts[i][0], cuts[i][-1] = box[i, 0], box[i, 1]
    out = []
    for idx in np.ndindex(*([split] * n)):
        part = np.array([[cuts[i][k], cuts[i][k + 1]] for i, k in enumerate(idx)])
        out.append((str(len(out)), Zonotope.from_box(part)))
    return out


def _rng(seed: int, piece: str, t: Fraction) -> np.random.Generator:
    """The random stream of one link: the seed, the piece and the link's start only."""
    return np.random.default_rng([seed, zlib.crc32(piece.encode()), t.numerator,
                                  t.denominator])


def _next_level(level: int, t1: Fraction, link_s: Fraction, res: LinkResult,
                max_level: int) -> int:
    """The next link's halvings: one more after a link whose γ had to grow 3 times or more (the
    loop moves fast there: a shorter link has a smaller γ, so a narrower U), one fewer after
    one that fitted at once, when the next start lies on the longer link's grid."""
    if res.retries >= 3 and level < max_level:
        return level + 1
    if res.retries == 0 and level > 0 and (t1 / (link_s / 2 ** (level - 1))).denominator == 1:
        return level - 1
    return level


class _Log:
    """The chain's JSON-lines file: header, then one line per link or split."""

    def __init__(self, path: str, header: dict) -> None:
        self.path = path
        self.lines: list[dict] = []
        if os.path.exists(path):
            with open(path, encoding="utf-8") as f:
                raw = f.read().split("\n")
            parsed = []
            for line in raw:
                try:
                    parsed.append(json.loads(line))
                except json.JSONDecodeError:
                    break                           # a torn last line: dropped below
            if parsed and parsed[0] == header:
                self.lines = parsed[1:]
            else:                                   # other options: start again
                os.replace(path, path + ".old")
        # the file rewritten to its whole lines (temp file, then rename): a torn line must not
        # swallow the next one appended
        with open(path + ".tmp", "w", encoding="utf-8") as f:
            f.write("".join(json.dumps(e) + "\n" for e in [header] + self.lines))
        os.replace(path + ".tmp", path)

    def add(self, entry: dict) -> None:
        """Append one line (flushed: a killed run loses at most this line)."""
        with open(self.path, "a", encoding="utf-8") as f:
            f.write(json.dumps(entry) + "\n")
            f.flush()
            os.fsync(f.fileno())
        self.lines.append(entry)


def _replay(log: _Log, pieces: list[tuple[str, Zonotope]]) -> tuple[dict, dict]:
    """(piece -> (next start time, halvings, start set) still open, counters) from the
    recorded lines."""
    state: dict[str, tuple[Fraction, int, Zonotope] | None] = {
        p: (Fraction(0), 0, z) for p, z in pieces}
    count = {"links": 0, "splits": 0, "checker_calls": 0, "widest_u": 0.0,
             "min_margin": math.inf}
    for e in log.lines:
        if e["kind"] == "link" and e["link"]["ok"] and e.get("property_ok"):
            state[e["piece"]] = (Fraction(e["t1"]), e["next_level"],
                                 zonotope_of(e["link"]["final"]))
            _count(count, e)
        elif e["kind"] == "shorter" and state.get(e["piece"]) is not None:
            t, _, z = state[e["piece"]]
            state[e["piece"]] = (t, e["level"], z)
        elif e["kind"] == "split":
            state[e["piece"]] = None
            for child, z in zip(e["children"], e["sets"]):
                state[child] = (Fraction(e["t0"]), e["level"], zonotope_of(z))
            count["splits"] += 1
    return {p: s for p, s in state.items() if s is not None}, count


def _count(count: dict, e: dict) -> None:
    """Add one proven link's numbers to the counters."""
    count["links"] += 1
    count["checker_calls"] += sum(e["link"].get("checker_rounds", []))
    for lo, hi in e["link"].get("proven_U") or []:
        count["widest_u"] = max(count["widest_u"], hi - lo)
    if e.get("margin") is not None:
        count["min_margin"] = min(count["min_margin"], e["margin"])


def _network_callables(system: ClosedLoopSystem, network_path: str) -> tuple[Callable, Callable]:
    """(controller on states for the simulations, evaluator on network-input rows for the fit),
    both onnxruntime with the network as shipped."""
    from reach.results.property import controller_for
    c = system.contract
    if c.n_latent:
        raise InputError(f"{system.name}: the set chain takes networks without latent inputs",
                         where="--system", fix="certify this system on the cell graph")
    ctl = controller_for(system, network_path)
    scale = np.asarray(c.state_scale, dtype=float)
    return ctl, (lambda rows: ctl(np.asarray(rows, dtype=float) * scale))


def run_chain(system: ClosedLoopSystem, network_path: str, period_s: float | None,
              run_dir: str, options: ChainOptions | None = None,
              reach_options: ReachOptions | None = None, verify_options: Any = None,
              echo: Callable[[str], None] = lambda s: None) -> ChainResult:
    """The chain of ``system``'s property into ``run_dir`` (module docstring); resumes."""
    from checker.options import VerifyOptions
    from reach.systems.inputs import load_controller
    options = options or ChainOptions()
    reach_options = reach_options or ReachOptions()
    verify_options = verify_options or VerifyOptions(timeout_s=options.link.checker_timeout_s)
    prop = system.time_property
    if not chain_applies(system):
        raise InputError(f"{system.name} has no box property for a set chain", where="--system",
                         fix="certify it on the cell graph")
    network = load_controller(network_path, system)
    controller, evaluate = _network_callables(system, network_path)
    link_s = period_s if period_s is not None else (options.link_s or default_link_s(system))
    n_links = _horizon(prop, link_s)
    if options.horizon_s is not None:
        n_links = min(n_links, max(1, round(options.horizon_s / link_s)))
    full = n_links * link_s >= prop.t_end_s - 1e-9
    split = options.split or _SPLIT.get(system.name, (1, 1))[period_s is not None]
    header = {"format": _FORMAT, "system": system.name, "period_s": period_s, "link_s": link_s,
              "options": options.to_dict(), "reach": vars(reach_options),
              "checker_timeout_s": verify_options.timeout_s}
    os.makedirs(run_dir, exist_ok=True)
    pieces = _pieces(np.asarray(prop.initial_box, dtype=float), split)
    header["initial_pieces"] = len(pieces)
    log = _Log(chain_file(run_dir, period_s), header)
    open_pieces, count = _replay(log, pieces)
    label = "continuous" if period_s is None else f"held every {period_s:g} s"
    aug = held_plant(system) if period_s is not None else None
    t_start, c_start = time.monotonic(), time.process_time()
    n_pieces = len(pieces) + 2 * count["splits"]
    result = ChainResult("unknown", "", label, file=log.path)
    end = Fraction(n_links) * Fraction(repr(link_s))
    step0 = Fraction(repr(link_s))
    max_level = 0 if period_s is not None else options.max_halvings
    stack = [(p, t, lv, z) for p, (t, lv, z) in sorted(open_pieces.items(), reverse=True)
             if t < end]
    echo(f"set chain ({label}): {len(pieces)} pieces from the initial box, {n_links} links of "
         f"{link_s:g} s each" + (f"; resumed: {count['links']} links done" if count["links"]
                                 else ""))
    reason = ""
    while stack:
        if time.monotonic() - t_start > options.max_seconds:
            reason = f"the wall budget of {options.max_seconds:g} s ran out"
            break
        piece, t, level, start = stack.pop()
        dt = step0 / 2 ** level
        t0 = float(t)
        rng = _rng(options.link.seed, piece, t)
        if period_s is None:
            res = continuous_link(system, network, controller, evaluate, start, t0, float(dt),
                                  options.link, reach_options, verify_options, rng)
        else:
            res = held_link(system, network, evaluate, aug, start, t0, float(dt), options.link,
                            reach_options, verify_options, rng)
        ok_prop, margin, why = (False, math.nan, res.reason)
        if res.ok:
            ok_prop, margin, why, res.worst_state = check_link_property(
                prop, t0, res.reach.step_s, res.boxes(system.n_states),
                res.final.box(), float(t + dt))
        nxt = _next_level(level, t + dt, step0, res, max_level) if res.ok else level
        entry = {"kind": "link", "piece": piece, "t0": str(t), "t1": str(t + dt),
                 "level": level, "next_level": nxt, "property_ok": ok_prop,
                 "margin": None if not math.isfinite(margin) else margin, "why": why,
                 "link": res.record()}
        log.add(entry)
        if res.ok and ok_prop:
            _count(count, entry)
            if t + dt < end:
                stack.append((piece, t + dt, nxt, res.final))
            continue
        if level < max_level:                   # a shorter link first: a smaller γ
            log.add({"kind": "shorter", "piece": piece, "t0": str(t), "level": level + 1})
            stack.append((piece, t, level + 1, start))
            continue
        if n_pieces + 2 > options.max_pieces:
            reason = f"piece {piece} at t = {t0:g} s: {why} (the piece limit " \
                     f"{options.max_pieces} is reached: no more splits)"
            break
        a, b = split_zonotope(start, res.worst_state)
        children = [str(n_pieces), str(n_pieces + 1)]
        log.add({"kind": "split", "piece": piece, "t0": str(t), "level": level, "why": why,
                 "children": children,
                 "sets": [{"center": z.center.tolist(), "generators": z.generators.tolist()}
                          for z in (a, b)]})
        count["splits"] += 1
        n_pieces += 2
        echo(f"  piece {piece} at t = {t0:g} s: {why}; split in two ({n_pieces} pieces)")
        stack.extend([(children[1], t, level, b), (children[0], t, level, a)])
    result.links, result.splits, result.pieces = count["links"], count["splits"], n_pieces
    result.checker_calls, result.widest_u = count["checker_calls"], count["widest_u"]
    result.min_margin = count["min_margin"]
    result.seconds = time.monotonic() - t_start
    result.cpu_seconds = time.process_time() - c_start
    if not stack and not reason and not full:
        result.reason = (f"links proven up to t = {n_links * link_s:g} s only (a shortened "
                         f"horizon; the property ends at {prop.t_end_s:g} s)")
    elif not stack and not reason:
        result.answer = "proven"
        result.reason = (f"{result.pieces - result.splits} pieces reach t = {prop.t_end_s:g} s "
                         f"with every link proven ({result.links} links, {result.splits} "
                         f"splits); smallest margin {result.min_margin:.4g}")
    else:
        result.reason = reason
    return result

"""The option dataclasses of the method: the ∞ Hz pipeline's per-cell steps, the cell-graph
properties, the fixed-frequency baseline and the sound control bounds.

Here, below every other layer and without numpy, so a front end can build its flags from the
fields' metadata (``reach.cli.flags``) without importing the engine.

The method (how many simulations, how wide γ, how U is padded, how often γ may grow) is one
frozen dataclass per algorithm, with the paper's values as defaults (read from its companion
code: ``sim_cell.py`` and ``runall_parallel.py``). The question (which network, which cells) is
not in here. Validation happens in ``__post_init__`` with one message shape:
``<Class>.<field> must be <range>, got <value>``.

Glossary (paper symbol -> field): bf -> ``bloat``, bf ×= 1.5 -> ``bloat_growth``, γ -> gamma
box, U -> residual bounds, padding of U (the paper's ``1 + uncertainty_bloat``) ->
``residual_scale``.
"""
from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field, fields, replace
from enum import Enum
from typing import Any

__all__ = ["SimMethod", "GammaGrowth", "PipelineOptions", "GraphOptions", "FixedFrequencyOptions",
           "graph_options_for", "P2_SECONDS", "ControlBoundsMode", "ControlBoundsOptions",
           "FLOAT_SAFETY", "options_hash",
           "options_to_dict", "option_help", "pass_hash_of"]


class SimMethod(Enum):
    """Fixed-step integrator of the closed-loop simulations (network called at every stage)."""

    EULER = "euler"
    HEUN = "heun"
    RK4 = "rk4"


class GammaGrowth(Enum):
    """How γ grows when a reach set (or an abstract simulation) leaves it.

    ``uniform`` is the paper's rule: every side moves out by bf·width, bf ×= 1.5 per retry.
    ``escape`` grows γ only towards where the abstract loop went: the new γ is the hull of the
    old γ and the escaping states (abstract-simulation hull, or the sound sets that left),
    those states widened by the initial bf. The paper's rule also widens the sides nothing
    crossed, which worsens the fit (larger U), which spreads the sets further: on AllInOne it
    leaves ~7 % of the cells unresolved. Either rule is only a choice of candidate γ; what
    makes a cell sound is unchanged (its sets stay inside the γ its model is fitted on).
    """

    UNIFORM = "uniform"
    ESCAPE = "escape"


def _check(cls: str, name: str, ok: bool, rule: str, value: Any) -> None:
    """Raise the uniform option error when ``ok`` is False."""
    if not ok:
        raise ValueError(f"{cls}.{name} must be {rule}, got {value!r}")


@dataclass(frozen=True)
class PipelineOptions:
    """Per-cell linearization and γ-fitting of the continuous-time (∞ Hz) pipeline."""

    n_sims: int = field(default=300, metadata={
        "help": "closed-loop simulations per cell (the 4 corners included)"})
    sim_time_s: float = field(default=1.0, metadata={
        "help": "length of each simulation [s]; equals the graph's time step"})
    sim_step_s: float = field(default=0.1, metadata={
        "help": "fixed integration step of the simulations [s] (the paper used adaptive RK45)"})
    sim_method: SimMethod = field(default=SimMethod.HEUN, metadata={
        "help": "integrator of the simulations: euler, heun or rk4"})
    # added after runs were stored: 0 (every cell runs all n_sims) hashes as before
    sim_stop: float = field(default=0.0, metadata={
        "omit_if": 0.0,
        "help": "sequential simulations: a cell's runs go in quarters of n_sims and stop "
                "(after two at least) once the hull of the cell and the end points moved by "
                "at most this fraction of its width over the last quarter (0 = every run, "
                "the paper's)"})
    n_regression: int = field(default=10000, metadata={
        "help": "samples of gamma x latents for the least-squares fit"})
    # added after runs were stored: 0 (every cell takes all n_regression rows) hashes as before
    regression_stop: float = field(default=0.0, metadata={
        "omit_if": 0.0,
        "help": "sequential regression: a cell's first fit takes its n_regression rows in "
                "eighths and stops (after two at least) once the fit and its residual range "
                "moved by at most this fraction of the residual width over the last eighth "
                "(0 = every row, the paper's sampling)"})
    bloat: float = field(default=0.2, metadata={
        "help": "initial widening of gamma per side, as a fraction of its width (paper bf)"})
    bloat_growth: float = field(default=1.5, metadata={
        "help": "bloat is multiplied by this when a reach set leaves gamma"})
    max_bloat_retries: int = field(default=12, metadata={
        "help": "retries with a larger gamma before a cell is reported UNRESOLVED"})
    gamma_growth: GammaGrowth = field(default=GammaGrowth.UNIFORM, metadata={
        "help": "how gamma grows on a retry: uniform (the paper's bf x= 1.5 on every side) or "
                "escape (only towards the states that left gamma)"})
    residual_scale: float = field(default=1.1, metadata={
        "help": "U = [min, max] residual, each end pushed away from 0 by this factor"})
    seed: int = field(default=0, metadata={
        "help": "random seed; each cell draws from its own stream (seed, cell id)"})

    def __post_init__(self) -> None:
        c = "PipelineOptions"
        _check(c, "n_sims", isinstance(self.n_sims, int) and self.n_sims >= 4, "an int >= 4",
               self.n_sims)
        _check(c, "sim_time_s", self.sim_time_s > 0, "> 0", self.sim_time_s)
        _check(c, "sim_step_s", 0 < self.sim_step_s <= self.sim_time_s,
               "in (0, sim_time_s]", self.sim_step_s)
        _check(c, "sim_method", isinstance(self.sim_method, SimMethod),
               "one of " + ", ".join(m.value for m in SimMethod), self.sim_method)
        _check(c, "n_regression", isinstance(self.n_regression, int) and self.n_regression >= 8,
               "an int >= 8", self.n_regression)
        _check(c, "regression_stop", 0 <= self.regression_stop < 1, "in [0, 1)",
               self.regression_stop)
        _check(c, "sim_stop", 0 <= self.sim_stop < 1, "in [0, 1)", self.sim_stop)
        _check(c, "bloat", 0 <= self.bloat <= 100, "in [0, 100]", self.bloat)
        _check(c, "bloat_growth", self.bloat_growth > 1, "> 1", self.bloat_growth)
        _check(c, "max_bloat_retries", isinstance(self.max_bloat_retries, int) and
               0 <= self.max_bloat_retries <= 50, "an int in [0, 50]", self.max_bloat_retries)
        _check(c, "gamma_growth", isinstance(self.gamma_growth, GammaGrowth),
               "one of " + ", ".join(m.value for m in GammaGrowth), self.gamma_growth)
        _check(c, "residual_scale", 1 <= self.residual_scale <= 100, "in [1, 100]",
               self.residual_scale)
        _check(c, "seed", isinstance(self.seed, int) and self.seed >= 0, "an int >= 0", self.seed)


@dataclass(frozen=True)
class GraphOptions:
    """The paper's two properties on the cell graph."""

    p2_initial_box: tuple[tuple[float, float], ...] = field(
        default=((-9.0, 9.0), (-10.0, 10.0)),
        metadata={"help": "P2 initial set, one (low, high) per state (TaxiNet: p, theta)"})
    p2_steps: int = field(default=30, metadata={
        "help": "P2 horizon in graph steps (30 steps of 1 s = 30 s)"})

    def __post_init__(self) -> None:
        c = "GraphOptions"
        _check(c, "p2_initial_box", all(len(b) == 2 and b[0] <= b[1]
                                         for b in self.p2_initial_box),
               "(low, high) pairs with low <= high", self.p2_initial_box)
        _check(c, "p2_steps", isinstance(self.p2_steps, int) and self.p2_steps >= 1,
               "an int >= 1", self.p2_steps)


def _jsonable(value: Any) -> Any:
    """Options as plain JSON values (enums by value, dataclasses as dicts)."""
    if isinstance(value, Enum):
        return value.value
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    return value


# -- the fixed-frequency baseline's method (reach_step.fixed_frequency runs it)
P2_SECONDS = 30.0   # the paper's P2 horizon (30 steps of 1 s at ∞ Hz)


@dataclass(frozen=True)
class FixedFrequencyOptions:
    """Method of the fixed-frequency baseline."""

    hz: float = field(default=1.0, metadata={"help": "control frequency f [Hz] (period 1/f)"})
    p2_seconds: float = field(default=P2_SECONDS, metadata={
        "help": "P2 horizon [s]; the graph runs round(p2_seconds * f) periods"})

    def __post_init__(self) -> None:
        if not (isinstance(self.hz, (int, float)) and 0 < self.hz < math.inf):
            raise ValueError(f"FixedFrequencyOptions.hz must be a finite number > 0, "
                             f"got {self.hz!r}")
        if not (isinstance(self.p2_seconds, (int, float)) and 0 < self.p2_seconds < math.inf):
            raise ValueError(f"FixedFrequencyOptions.p2_seconds must be a finite number > 0, "
                             f"got {self.p2_seconds!r}")
        if round(self.p2_seconds * self.hz) < 1:
            raise ValueError(f"FixedFrequencyOptions: p2_seconds * hz must be >= 0.5 (one "
                             f"period at least), got {self.p2_seconds * self.hz!r}")

    @property
    def period_s(self) -> float:
        """T = 1/f [s]."""
        return 1.0 / float(self.hz)

    @property
    def p2_steps(self) -> int:
        """Graph steps of P2: round(p2_seconds · f)."""
        return int(round(self.p2_seconds * self.hz))


def graph_options_for(options: FixedFrequencyOptions,
                      base: GraphOptions | None = None) -> GraphOptions:
    """The ∞ Hz graph options with P2's horizon in control periods."""
    return replace(base or GraphOptions(), p2_steps=options.p2_steps)


# -- the control bounds' method (reach.engine.bounds.control_bounds computes them)
# the float32 safety factor of sound bounds that runs made before it was an option used
# (checker.options.VerifyOptions.float_safety then); tests pin that the two agree
FLOAT_SAFETY = 4.0


class ControlBoundsMode(Enum):
    """How the per-cell control interval is obtained."""

    SOUND = "sound"
    SAMPLED = "sampled"   # the paper's: unsound


@dataclass(frozen=True)
class ControlBoundsOptions:
    """Options of :func:`compute_control_bounds` (defaults: the paper's)."""

    mode: ControlBoundsMode = ControlBoundsMode.SOUND
    tolerance_deg: float = field(default=0.05, metadata={      # sound mode's stopping rule
        "flag": "--cb-tolerance",
        "help": "sound mode: stop refining when bound - best sample <= this [deg]"})
    samples_per_cell: int = field(default=256, metadata={
        "flag": "--cb-samples", "help": "random samples per cell, plus the 16 corners"})
    # BaB budget per cell and direction (the bound stays sound); a block of n cells shares
    # 2 n x this for both directions, its first 16 x 16 latent grid included. On 128 random
    # AllInOne cells (whole 2 x 2 blocks, as a full-grid run forms them) the mean width minus
    # the largest range PGD finds is 0.19 deg at 500 against 0.42 at 250, for 1.7 x the CPU
    # (deeper boxes have fewer unstable neurons and inherit their parent's bounds, so they
    # cost less); docs/benchmarks-history.md "control bounds: the budget". reach certify
    # keeps 250 for its first pass (CertifyOptions.max_boxes): its loosest-cells pass spends
    # the rest there.
    max_boxes_per_cell: int = field(default=500, metadata={
        "flag": "--cb-max-boxes",
        "help": "sound mode: branch-and-bound budget per cell and direction (a block of n cells "
                "shares 2n x this for both directions); the bound stays sound, only wider"})
    batch_boxes: int = 4096            # boxes per bounder call
    float_margin_deg: float = 0.0      # extra outward margin on top of the bounder's own
    seed: int = 0
    # consecutive splits that did not help (child gap > 90 % of the parent's) before a box
    # falls back from the gradient rule to the widest dimension; see _split_dims. Added later,
    # so at 1 (what older runs did) it stays out of the options hash (they keep matching).
    stuck_splits: int = field(default=2, metadata={
        "omit_if": 1, "flag": "--cb-stuck-splits",
        "help": "sound mode: splits in a row that do not narrow a box's gap (by 10 %%) before it "
                "is bisected along its widest dimension instead of the gradient's (default 2; 1 "
                "bisects after a single such split; 2 gives tighter bounds for the same budget "
                "on AllInOne.onnx, see `python -m perf.run_all --only branching_rule`)"})
    # cells per state of the blocks that share one BaB tree (compiled bounder only; see
    # reach.engine.bounds.block_bab). 1: a tree per cell, what older runs did.
    block_side: int = field(default=2, metadata={
        "omit_if": 1, "flag": "--cb-block-side",
        "help": "sound mode, compiled engine: cells per state of the aligned blocks that share "
                "one branch-and-bound tree, each cell still getting its own bound from the "
                "leaves' linear CROWN bounds (default 2 = 2x2 blocks; 1 = a tree per cell)"})
    # factor on the derived float32 rounding bound each sound bound is pushed out by (the
    # verifier's VerifyOptions.float_safety, 4, which runs before it was an option used): an
    # option of the run, so another value can never reuse stored bounds
    float_safety: float = field(default=FLOAT_SAFETY, metadata={
        "omit_if": FLOAT_SAFETY, "flag": "--cb-float-safety",
        "help": "sound mode: factor (>= 1) on the derived float32 rounding bound that each "
                "bound is pushed out by (default 4; part of the run's options)"})
    # after the block tree's budget is spent, this many of its open leaves per cell and side
    # (the worst first) get ``alpha_steps`` alpha-CROWN steps on their output pass
    # (reach.engine.bounds.block_bab._alpha_refine; compiled bounder only). 0: none, what older
    # runs did. On 32 AllInOne cells 50 x 10 took the mean width 2.12 -> 1.97 deg (width
    # minus PGD range 0.49 -> 0.35); 100 leaves or 20 steps gain < 0.01 deg more, 5 steps
    # lose 0.016 (BENCHMARKS.md "control bounds")
    alpha_leaves: int = field(default=50, metadata={
        "omit_if": 0, "flag": "--cb-alpha-leaves",
        "help": "sound mode, compiled engine: once a block tree's budget is spent, its open "
                "leaves of largest gap, up to this many per cell and side, get their output "
                "bound re-optimised by alpha-CROWN (the lower ReLU slopes; every slope in "
                "[0, 1] is valid; 0 = none)"})
    alpha_steps: int = field(default=10, metadata={
        "omit_if": 0, "flag": "--cb-alpha-steps",
        "help": "sound mode: Adam steps of that alpha-CROWN pass per leaf (default 10; "
                "0 = none)"})
    # block trees: rank split dimensions by the leaf's CROWN line slopes instead of a
    # finite-difference gradient at its midpoint (no network evaluations; block_bab.
    # _line_split_dims; on 32 AllInOne cells mean width 2.19 -> 2.12 deg with less CPU).
    # False: the gradient, what older runs did.
    line_split: bool = field(default=True, metadata={"omit_if": False})

    def __post_init__(self) -> None:
        if not isinstance(self.mode, ControlBoundsMode):
            raise ValueError(f"ControlBoundsOptions.mode must be a ControlBoundsMode, "
                             f"got {self.mode!r}")
        for name, ok, rule in (("tolerance_deg", self.tolerance_deg > 0, "> 0"),
                               ("float_margin_deg", self.float_margin_deg >= 0, ">= 0")):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and ok):
                raise ValueError(f"ControlBoundsOptions.{name} must be a finite number {rule}, "
                                 f"got {v!r}")
        if not (isinstance(self.float_safety, (int, float)) and math.isfinite(self.float_safety)
                and self.float_safety >= 1.0):
            raise ValueError("ControlBoundsOptions.float_safety must be a finite number >= 1, "
                             f"got {self.float_safety!r}")
        for name in ("samples_per_cell", "max_boxes_per_cell", "batch_boxes", "stuck_splits",
                     "block_side"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 1):
                raise ValueError(f"ControlBoundsOptions.{name} must be an integer >= 1, "
                                 f"got {v!r}")
        if not isinstance(self.line_split, bool):
            raise ValueError(f"ControlBoundsOptions.line_split must be True or False, "
                             f"got {self.line_split!r}")
        for name in ("alpha_leaves", "alpha_steps"):
            v = getattr(self, name)
            if not (isinstance(v, int) and v >= 0):
                raise ValueError(f"ControlBoundsOptions.{name} must be an integer >= 0, "
                                 f"got {v!r}")


def options_to_dict(opts: Any) -> dict:
    """A dataclass of options as a JSON-ready dict.

    A field added after runs were stored carries ``metadata={"omit_if": v}``, v being the
    value those older runs behaved as: at v it is left out, so the dict (and
    :func:`options_hash`) of every older run stays the same and resuming or reusing it still
    matches; any other value is written. (Keyed on v, not on the default, so a later change of
    the default cannot make new results hash like old ones.)"""
    out = asdict(opts)
    for f in fields(opts):
        if "omit_if" in f.metadata and out.get(f.name) == f.metadata["omit_if"]:
            del out[f.name]
    return _jsonable(out)


def options_hash(*parts: Any) -> str:
    """sha256 (first 16 hex) of the canonical JSON of dataclasses / plain values."""
    norm = [options_to_dict(p) if hasattr(p, "__dataclass_fields__") else _jsonable(p)
            for p in parts]
    text = json.dumps(norm, sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def pass_hash_of(parts: list) -> str:
    """sha256 (first 16 hex) of ``json.dumps(parts, sort_keys=True)``: the hash a later pass
    (``reach verify``, with or without ``--u-from-bounds``) stores in each cell's fields. Its
    JSON spelling (default separators) is that of the hashes already stored, so existing runs
    keep counting their verified cells as done."""
    return hashlib.sha256(json.dumps(parts, sort_keys=True).encode()).hexdigest()[:16]


def option_help(cls: type) -> dict[str, str]:
    """Field name -> help string, for front ends building ``--help`` from the one registry."""
    return {f.name: f.metadata.get("help", "") for f in fields(cls)}

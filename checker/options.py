"""How the verifier works: one frozen options object for :func:`checker.verify.verify`.

The question (network + spec) and the method (these options) are separate objects. Defaults are
tuned for the small-input ReLU controllers of this project (4 inputs, ~200k multiply-adds) on a
CPU; every field is validated in ``__post_init__`` with a message naming the option, the allowed
range and the value received. Front ends build this object from flags (``VerifyOptions(**d)``);
unknown keys fail because the dataclass is frozen and has no ``**kwargs``.
"""
from __future__ import annotations

from dataclasses import dataclass, field, fields

from checker.errors import InputError

__all__ = ["MAX_SECONDS", "VerifyOptions"]

# The longest budget a time option takes (about 31 years): "no limit" is a large finite number,
# never inf (an infinite deadline overflows the solver's and the OS's timers), and a value such
# as 1e400 (read as inf) is a typo, refused where it is given.
MAX_SECONDS = 1e9


def _opt(default, help_text: str):
    return field(default=default, metadata={"help": help_text})


@dataclass(frozen=True)
class VerifyOptions:
    """Configuration of falsifier, bounds, branch and bound and MILP (see field help)."""

    timeout_s: float = _opt(300.0, "wall-clock budget of one verify() call in seconds")
    device: str = _opt("cpu", "'cpu' (numpy float64) or 'cuda' (torch; needs a GPU)")
    seed: int = _opt(0, "seed of every random choice (sampling, PGD restarts)")
    falsify_samples: int = _opt(512, "random + corner samples per query before PGD")
    pgd_steps: int = _opt(40, "projected-gradient steps on the property margin")
    pgd_restarts: int = _opt(16, "parallel PGD starting points per query")
    attack_every: int = _opt(5000, "a round of cell-projected PGD after every this many boxes "
                                   "bounded by branch and bound (a ReLU-split subdomain counts "
                                   "as 1 + beta_steps boxes); 0 = off ...")
    attack_rounds: int = _opt(8, "... and at most this many rounds (counted in work, never in "
                                 "time: the same rounds at the same points of the search on "
                                 "every run)")
    attack_points: int = _opt(8192, "starting points of one cell-PGD round")
    attack_steps: int = _opt(40, "PGD steps of one cell-PGD round")
    box_pgd_steps: int = _opt(8, "sign-gradient steps from the centre and the linear-bound "
                                 "minimiser of every open branch-and-bound box, inside the "
                                 "box (0 = just those two points)")
    alpha_steps: int = _opt(0, "alpha-CROWN slope-optimisation steps on undecided boxes "
                                "(0 = plain CROWN)")
    bab_batch: int = _opt(128, "boxes bounded together in one branch-and-bound step")
    split_trials: int = _opt(3, "input dimensions tried per split (bound both halves of each, "
                                "keep the best): the ones with the largest slope x width "
                                "(filtered smart branching)")
    split_score: str = _opt("hybrid", "how trial splits are scored: 'full' (CROWN on both "
                                       "halves of every candidate), 'cheap' (parent ReLU bounds "
                                       "and lines + IBP, full CROWN only on the halves kept and "
                                       "not already refuted) or 'hybrid' (full while a box is "
                                       "shallower than split_full_depth, then cheap)")
    split_full_depth: int = _opt(8, "with split_score 'hybrid': boxes split fewer times than "
                                    "this are scored 'full' ...")
    split_full_boxes: int = _opt(1500, "... and so is every box while fewer than this many "
                                       "boxes have been bounded")
    bab_mode: str = _opt("auto", "what branch and bound splits: 'input' (halve input intervals), "
                                 "'relu' (split unstable ReLUs, beta-CROWN bounds; ReLU networks) "
                                 "or 'auto' (relu when the network has more than "
                                 "relu_split_inputs inputs and only ReLUs, else input)")
    relu_split_inputs: int = _opt(8, "with bab_mode 'auto': input dimension above which ReLUs "
                                     "are split instead of inputs")
    beta_steps: int = _opt(20, "alpha/beta optimisation steps per open subdomain of the ReLU "
                               "split search (0 = plain CROWN with clamped splits)")
    branch_candidates: int = _opt(4, "ReLUs tried per split in the ReLU split search (the best "
                                     "by BaBSR's intercept score; both children bounded, the "
                                     "least gap kept)")
    relu_leaf_unstable: int = _opt(2, "a ReLU-split subdomain with at most this many unstable "
                                      "ReLUs goes to the MILP leaf (complete)")
    bab_max_boxes: int = _opt(2_000_000, "give up (UNKNOWN) after bounding this many boxes")
    # On the paper's conformance sides a leaf MILP (0.1-0.3 s) costs as much as ~100-300 boxes,
    # and at depth 18-24 splitting on closed the subtrees sooner (measured: 30_30 upper 17 s
    # without MILP, 30 s with it at depth 24); the MILP stays as the complete fallback for boxes
    # that splitting does not close.
    milp_depth: int = _opt(40, "an undecided box split this many times goes to the MILP ...")
    milp_max_unstable: int = _opt(32, "... and has at most this many unstable ReLUs (else it is "
                                      "split further)")
    milp_time_limit_s: float = _opt(20.0, "time limit of one leaf MILP (killed if ignored)")
    float_safety: float = _opt(4.0, "factor on the derived float32 rounding bound that an "
                                    "'unsat' margin must exceed")

    def __post_init__(self) -> None:
        def bad(name: str, allowed: str) -> InputError:
            return InputError(f"option {name} must be {allowed}, got {getattr(self, name)!r}",
                              where=f"VerifyOptions.{name}", fix=f"give {name} {allowed}")

        for name in ("timeout_s", "milp_time_limit_s"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or isinstance(v, bool) or \
                    not 0 < v <= MAX_SECONDS:
                raise bad(name, "a number > 0 and at most 1e9 seconds (finite)")
        if self.split_score not in ("full", "cheap", "hybrid"):
            raise bad("split_score", "'full', 'cheap' or 'hybrid'")
        if self.bab_mode not in ("auto", "input", "relu"):
            raise bad("bab_mode", "'auto', 'input' or 'relu'")
        if self.device not in ("cpu", "cuda"):
            raise bad("device", "'cpu' or 'cuda'")
        for name, lo in (("seed", 0), ("falsify_samples", 0), ("pgd_steps", 0),
                         ("pgd_restarts", 1), ("attack_every", 0), ("attack_rounds", 0), ("attack_points", 1),
                         ("attack_steps", 1),
                         ("box_pgd_steps", 0), ("alpha_steps", 0), ("bab_batch", 1),
                         ("split_trials", 1), ("split_full_depth", 0), ("split_full_boxes", 0),
                         ("bab_max_boxes", 1),
                         ("relu_split_inputs", 0), ("beta_steps", 0), ("branch_candidates", 1),
                         ("relu_leaf_unstable", 0), ("milp_depth", 1), ("milp_max_unstable", 0)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < lo:
                raise bad(name, f"an integer >= {lo}")
        if not isinstance(self.float_safety, (int, float)) or not self.float_safety >= 1.0:
            raise bad("float_safety", "a number >= 1")

    @classmethod
    def help_texts(cls) -> dict[str, str]:
        """Field name -> help string (for --help of the front ends)."""
        return {f.name: f.metadata["help"] for f in fields(cls)}

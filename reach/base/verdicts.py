"""The closed sets of outcomes a cell's computation ends in (the values are what the store holds).

:class:`ReachStatus` is how one reach step ended; :class:`VerifiedStatus` how a cell's proof of
U ended. Here, below the engine, because the store's readers (the summary, the passes' tallies)
count them without running any of the engine.
"""
from __future__ import annotations

from enum import Enum

__all__ = ["ReachStatus", "VerifiedStatus"]


class ReachStatus(Enum):
    """How a one-step computation ended."""

    OK = "ok"
    LEFT_REGION = "left_region"
    EXPLODED = "exploded"


class VerifiedStatus(str, Enum):
    """Per-cell outcome of the verified pass (the value is what the store holds)."""

    VERIFIED = "verified"                    # U verified, reach inside γ: usable edges
    VERIFIED_UNRESOLVED = "verified_unresolved"   # U verified but the reach left γ: unsafe
    UNDECIDED = "undecided"                  # a side TIMEOUT/UNKNOWN: nothing claimed, unsafe
    NOT_CHECKED = "not_checked"              # already unsafe in the sampled graph: unsafe

"""The export's choices as plain enums: query form, quantified domain, default timeout.

Standard library only, so ``vnngen export --help`` lists the choices without loading numpy or
onnx; :mod:`vnngen.network` and :mod:`vnngen.models` re-export ``Form`` and ``Domain``.
"""
from __future__ import annotations

from enum import Enum

__all__ = ["DEFAULT_TIMEOUT_S", "Domain", "Form"]

DEFAULT_TIMEOUT_S = 120.0      # per-instance timeout of an exported benchmark [s]


class Form(Enum):
    """How a cell's query is split between network and property."""

    SKIP = "skip"
    PERCELL = "percell"
    IO = "io"
    PORTABLE = "portable"


class Domain(Enum):
    """Which state box the query quantifies over (latents always span their full range)."""

    GAMMA = "gamma"   # γ × latents: the region the model must hold on (sound choice, default)
    CELL = "cell"     # cell × latents: what the VNN-COMP 2024 benchmark used

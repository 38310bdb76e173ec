"""What one certify stage reports: the cells it computed and skipped, its seconds."""
from __future__ import annotations

from dataclasses import dataclass, field


@dataclass
class StageReport:
    """One stage: what it computed and skipped, its seconds."""

    name: str
    computed: int
    skipped: int
    seconds: float
    detail: dict = field(default_factory=dict)

"""Shared fixtures: paths to ../shared and small systems."""
from __future__ import annotations

import os
from pathlib import Path

# One BLAS/OpenMP thread per test process: the suites are many small batched evaluations, where
# thread start-up costs more than it gains (and CI has 2 cores).
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
PAPER_ONNX = SHARED / "taxinet" / "AllInOne.onnx"
LINEARIZENN = SHARED / "vnncomp2024" / "linearizenn"


@pytest.fixture
def paper_onnx() -> Path:
    """The paper's network; skips when ../shared is absent."""
    if not PAPER_ONNX.exists():
        pytest.skip("../shared/taxinet/AllInOne.onnx not present")
    return PAPER_ONNX

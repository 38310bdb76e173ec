"""Shared fixtures: paths to ../shared and small systems."""
from __future__ import annotations

import os
from pathlib import Path

# One BLAS/OpenMP thread per test process: the suites are many small batched evaluations, where
# thread start-up costs more than it gains (and CI has 2 cores).
os.environ.setdefault("OMP_NUM_THREADS", "1")

import pytest
from hypothesis import HealthCheck, settings
from hypothesis.database import DirectoryBasedExampleDatabase

# Property-based fuzzing (tests/checker/io/test_fuzz_*.py): the default profile is derandomized
# and sized for CI (a few thousand cases, ~30 s in all); HYPOTHESIS_PROFILE=fuzz runs 25x more
# with fresh randomness (`make fuzz`).
settings.register_profile("default", deadline=None, derandomize=True, print_blob=True,
                          database=None,
                          suppress_health_check=[HealthCheck.too_slow,
                                                 HealthCheck.filter_too_much])
settings.register_profile("fuzz", parent=settings.get_profile("default"), derandomize=False,
                          database=DirectoryBasedExampleDatabase(".hypothesis/examples"))
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "default"))
FUZZ_SCALE = 25 if os.environ.get("HYPOTHESIS_PROFILE") == "fuzz" else 1

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
PAPER_ONNX = SHARED / "taxinet" / "AllInOne.onnx"
LINEARIZENN = SHARED / "vnncomp2024" / "linearizenn"


@pytest.fixture
def paper_onnx() -> Path:
    """The paper's network; skips when ../shared is absent."""
    if not PAPER_ONNX.exists():
        pytest.skip("../shared/taxinet/AllInOne.onnx not present")
    return PAPER_ONNX

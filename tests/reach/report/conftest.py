"""Runs for the report tests: hand-made stores (exact P1/P2) and a real fixed-frequency run."""
from __future__ import annotations

from pathlib import Path

import pytest

from reach.base.options import ControlBoundsMode, ControlBoundsOptions
from reach.base.options import FixedFrequencyOptions
from reach.engine.reach_step.reachability import ReachOptions
from reach.passes.fixed import run_fixed
from reach.passes.scaffold import RunRequest
from reach.store.run_store import RunStore
from reach.systems.taxinet import taxinet
from tests.reach.baseline_helpers import write_random_mlp


def make_store(path: Path, successors: dict[int, list[int]], unsafe: set[int], grid=(3, 3),
               meta: dict | None = None, verified: bool = False) -> str:
    """A run store with the given edges; cells in ``unsafe`` leave the grid."""
    system = taxinet(grid)
    with RunStore.open(str(path), create=True) as st:
        st.set_meta({"system": "taxinet", "grid": list(grid), "network": "none",
                     "network_sha256": "0", "options_hash": "h", **(meta or {})})
        for k, succ in successors.items():
            st.put_cell(k, {"id": f"cell_{k}", "index": list(system.grid.index_of(k)),
                            "box": system.grid.box(k).tolist(),
                            "gamma": system.grid.box(k).tolist(), "slope": [0.1, -0.2],
                            "intercept": 0.5, "U": [-1.0, 1.0], "bloat": 0.2,
                            "successors": [f"cell_{m}" for m in succ],
                            "leaves_grid": k in unsafe, "status": "ok",
                            "verified_U": [-1.2, 1.2] if verified else None,
                            "control_bounds": None,
                            **({"verified_status": "verified", "verified_leaves_grid": k in unsafe,
                                "verified_successors": [f"cell_{m}" for m in succ if m != 5]}
                               if verified and k != 4 else {})}, "h", {"seconds": 2.0})
    return str(path)


@pytest.fixture(scope="session")
def fixed_run(tmp_path_factory) -> str:
    """A real 10 Hz run on an 8x8 grid with a small random controller (sampled bounds)."""
    d = tmp_path_factory.mktemp("fixed")
    net = write_random_mlp(d / "rand.onnx", seed=2)
    out = str(d / "hz10")
    run_fixed(RunRequest(str(net), out, grid_shape=(8, 8)), FixedFrequencyOptions(hz=10),
              ControlBoundsOptions(mode=ControlBoundsMode.SAMPLED), ReachOptions(),
              progress=False)
    return out

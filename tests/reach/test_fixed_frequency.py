"""Fixed-frequency baseline: held-control trajectories stay in the reported cells; run + resume."""
from __future__ import annotations

import math

import numpy as np
import pytest

from reach.base.options import ControlBoundsMode, ControlBoundsOptions
from reach.base.options import FixedFrequencyOptions, graph_options_for
from reach.engine.reach_step.fixed_frequency import fixed_frequency_cell, fixed_frequency_cells
from reach.engine.reach_step.reachability import ReachOptions
from reach.passes.fixed import run_fixed
from reach.passes.scaffold import RunRequest
from reach.engine.bounds.cell_lines import line_pair
from reach.store.run_store import RunStore
from reach.systems.taxinet import taxinet
from tests.helpers import rk4_held_step
from tests.reach.baseline_helpers import write_random_mlp


def _held_trajectories(system, box, lo, hi, period, n, rng, substeps=40):
    """RK4 runs from random starts in box with a constant φ in [lo, hi] (ends included)."""
    x = rng.uniform(box[:, 0], box[:, 1], (n, box.shape[0]))
    phi = rng.uniform(lo, hi, n)
    phi[: n // 4], phi[n // 4: n // 2] = lo, hi
    f, h, path = system.plant.f, period / substeps, [x]
    for _ in range(substeps):
        x = rk4_held_step(f, x, phi, h)
        path.append(x)
    return np.stack(path)                                   # (substeps + 1, n, d)


@pytest.mark.parametrize("hz", [1.0, 2.0, 10.0, 100.0])
def test_held_control_trajectories_end_in_successors(hz):
    system = taxinet((32, 32))
    grid, rng = system.grid, np.random.default_rng(int(hz))
    opts = FixedFrequencyOptions(hz=hz)
    for k in rng.choice(grid.n_cells, 6, replace=False):
        lo = float(rng.uniform(-8, 4))
        hi = lo + float(rng.uniform(0.0, 4.0))
        res = fixed_frequency_cell(system, int(k), (lo, hi), opts, ReachOptions())
        assert res.status == "ok"
        path = _held_trajectories(system, grid.box(int(k)), lo, hi, opts.period_s, 400, rng)
        # every state of the period is in the hull (it contains the time-interval boxes)
        assert np.all(path >= res.period_hull[:, 0] - 1e-9)
        assert np.all(path <= res.period_hull[:, 1] + 1e-9)
        ends = path[-1]
        inside = np.all((ends >= np.array(grid.low)) & (ends <= np.array(grid.high)), axis=1)
        if not inside.all() or np.any(path < np.array(grid.low)) or \
                np.any(path > np.array(grid.high)):
            assert res.leaves_grid
        if not inside.any():
            continue
        boxes = np.stack([grid.box(m) for m in res.successors])
        for e in ends[inside]:
            assert np.any(np.all((e >= boxes[:, :, 0] - 1e-9) & (e <= boxes[:, :, 1] + 1e-9),
                                 axis=1)), f"end state {e} of cell_{k} outside its successors"


def test_high_frequency_keeps_the_cell_itself():
    """At 100 Hz a cell reaches itself within one period: the graph has self-loops."""
    system = taxinet((128, 128))
    k = system.grid.flat_of((64, 64))
    res = fixed_frequency_cell(system, k, (-1.0, 0.5), FixedFrequencyOptions(hz=100),
                               ReachOptions())
    assert k in res.successors and not res.leaves_grid


def test_a_cell_at_the_edge_leaves_the_grid():
    system = taxinet((16, 16))
    k = system.grid.flat_of((15, 15))          # p near 10 m, θ near 30 deg, steering right
    res = fixed_frequency_cell(system, k, (5.0, 10.0), FixedFrequencyOptions(hz=1),
                               ReachOptions())
    assert res.leaves_grid


def test_options_and_p2_horizon():
    assert FixedFrequencyOptions(hz=10).p2_steps == 300
    assert FixedFrequencyOptions(hz=2).period_s == 0.5
    assert graph_options_for(FixedFrequencyOptions(hz=100)).p2_steps == 3000
    for bad in (0, -1, math.inf, "10"):
        with pytest.raises(ValueError, match="hz"):
            FixedFrequencyOptions(hz=bad)
    with pytest.raises(ValueError):
        fixed_frequency_cell(taxinet((4, 4)), 0, (1.0, 0.0), FixedFrequencyOptions(),
                             ReachOptions())


def test_run_stores_control_bounds_and_resumes(tmp_path):
    net = write_random_mlp(tmp_path / "rand.onnx", seed=1)
    out = str(tmp_path / "run")
    req = RunRequest(str(net), out, cells=list(range(10, 22)), grid_shape=(8, 8))
    cb = ControlBoundsOptions(mode=ControlBoundsMode.SOUND)
    rep = run_fixed(req, FixedFrequencyOptions(hz=10), cb, ReachOptions(), chunk_cells=5,
                    progress=False)
    assert rep.computed == 12
    with RunStore.open(out) as st:
        meta = st.meta()
        assert meta["hz"] == 10.0 and meta["control_bounds_mode"] == "sound"
        assert meta["wall_seconds"] > 0
        m = st.cell(15)
        lo, hi = m["control_bounds"]
        assert lo <= m["control_bounds_sampled"][0] <= m["control_bounds_sampled"][1] <= hi
        assert m["slope"] == [0.0, 0.0] and m["U"][0] == pytest.approx(lo - m["intercept"])
        assert m["control_bounds_sound"] is True
        assert "control_lines" not in m      # a DAG: the numpy engine's trees make no lines
    again = run_fixed(req, FixedFrequencyOptions(hz=10), cb, ReachOptions(), progress=False)
    assert again.computed == 0 and again.skipped == 12


def test_a_chain_network_run_stores_the_sound_lines(tmp_path):
    from tests.checker.nets import save_relu_net

    net = save_relu_net(tmp_path / "chain.onnx", np.random.default_rng(2), 4, [16, 16], 1,
                        False, batch=False)
    out = str(tmp_path / "run")
    run_fixed(RunRequest(str(net), out, cells=[9, 10, 17, 18], grid_shape=(8, 8)),
              FixedFrequencyOptions(hz=10), ControlBoundsOptions(max_boxes_per_cell=40),
              ReachOptions(), progress=False)
    with RunStore.open(out) as st:
        for k in (9, 10, 17, 18):
            m = st.cell(k)
            low, upp = line_pair(m["control_lines"])
            box = np.asarray(m["box"])
            # below / above every network value seen in the cell
            assert (low[:-1, None] * box).min(axis=1).sum() + low[-1] <= \
                m["control_bounds_sampled"][0]
            assert (upp[:-1, None] * box).max(axis=1).sum() + upp[-1] >= \
                m["control_bounds_sampled"][1]


def test_control_bounds_are_reused_across_frequencies(tmp_path):
    from checker.errors import InputError

    net = write_random_mlp(tmp_path / "rand.onnx", seed=1)
    cells = list(range(20, 26))
    cb = ControlBoundsOptions(max_boxes_per_cell=50)
    a, b = str(tmp_path / "a"), str(tmp_path / "b")
    run_fixed(RunRequest(str(net), a, cells=cells, grid_shape=(8, 8)),
              FixedFrequencyOptions(hz=10), cb, ReachOptions(), progress=False)
    run_fixed(RunRequest(str(net), b, cells=cells + [30], grid_shape=(8, 8)),
              FixedFrequencyOptions(hz=1), cb, ReachOptions(), progress=False, bounds_from=a)
    with RunStore.open(a) as sa, RunStore.open(b) as sb:
        for k in cells:
            assert sa.cell(k)["control_bounds"] == sb.cell(k)["control_bounds"]
        assert sb.cell(30)["control_bounds"] is not None
    with pytest.raises(InputError, match="other control-bound options"):
        run_fixed(RunRequest(str(net), str(tmp_path / "c"), cells=cells, grid_shape=(8, 8)),
                  FixedFrequencyOptions(hz=2), ControlBoundsOptions(max_boxes_per_cell=60),
                  ReachOptions(), progress=False, bounds_from=a)


@pytest.mark.parametrize("hz", [1.0, 100.0])
def test_cells_reached_together_end_as_each_one_alone(hz):
    """The run's chunks reach their periods together (speed only): every cell's status,
    successors and grid exit are the one-cell engine's, its sets equal to float rounding, and
    held-control trajectories stay in the batched hull (a cell that leaves the grid, and one
    whose engine fails, included)."""
    system = taxinet((32, 32))
    rng = np.random.default_rng(7)
    opts = FixedFrequencyOptions(hz=hz)
    ks = [int(k) for k in rng.choice(system.grid.n_cells, 10, replace=False)] + [0, 1023]
    items = [(k, (float(lo), float(lo + w))) for k, lo, w in
             zip(ks, rng.uniform(-8, 4, len(ks)), rng.uniform(0.0, 4.0, len(ks)))]
    items[-1] = (items[-1][0], (-85.0, 85.0))            # tan blows up: at 1 Hz the engine stops
    together = fixed_frequency_cells(system, items, opts, ReachOptions())
    assert [r.k for r in together] == ks
    for r, (k, cb) in zip(together, items):
        alone = fixed_frequency_cell(system, k, cb, opts, ReachOptions())
        assert (r.status, r.successors, r.leaves_grid) == \
            (alone.status, alone.successors, alone.leaves_grid), k
        if r.period_hull is None:
            assert alone.period_hull is None
            continue
        assert np.allclose(r.period_hull, alone.period_hull, rtol=0, atol=1e-9)
        path = _held_trajectories(system, system.grid.box(k), *cb, opts.period_s, 200, rng)
        assert np.all(path >= r.period_hull[:, 0] - 1e-9)
        assert np.all(path <= r.period_hull[:, 1] + 1e-9)
    assert any(r.leaves_grid for r in together)
    if hz == 1.0:                                        # a second of |φ| up to 85 deg
        assert together[-1].status == "unresolved" and "EXPLODED" in together[-1].message
    assert fixed_frequency_cells(system, [], opts, ReachOptions()) == []


def test_reach_run_hz_honours_chunk_cells(tmp_path, monkeypatch):
    """`reach run --hz F --chunk-cells N` hands N to the fixed-frequency driver (which
    otherwise uses its own 64), and rejects N < 1 in one line."""
    import reach.passes.fixed as fp
    from reach.cli.main import main

    seen: list[dict] = []
    real = fp.run_fixed

    def spy(*args, **kwargs):
        seen.append(kwargs)
        return real(*args, **kwargs)
    monkeypatch.setattr(fp, "run_fixed", spy)
    net = write_random_mlp(tmp_path / "rand.onnx", seed=1)
    argv = ["run", "--network", str(net), "--grid", "8x8", "--cells", "10-13", "--hz", "10",
            "--workers", "1", "--no-progress"]
    assert main([*argv, "--out", str(tmp_path / "a"), "--chunk-cells", "3"]) == 0
    assert main([*argv, "--out", str(tmp_path / "b")]) == 0
    assert seen[0]["chunk_cells"] == 3 and "chunk_cells" not in seen[1]
    assert main([*argv, "--out", str(tmp_path / "c"), "--chunk-cells", "0"]) == 2

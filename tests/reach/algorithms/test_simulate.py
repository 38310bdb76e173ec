"""Closed-loop simulation: corners first, exact on a loop with a known solution, fresh latents."""
from __future__ import annotations

import numpy as np
import pytest

from reach.engine.abstraction.samples import start_states
from reach.engine.abstraction.simulate import simulate
from reach.base.options import PipelineOptions, SimMethod
from reach.systems import taxinet


def test_start_states_include_corners():
    box = np.array([[0.0, 1.0], [2.0, 3.0]])
    s = start_states(box, 10, np.random.default_rng(0))
    assert s.shape == (10, 2)
    assert {tuple(r) for r in s[:4]} == {(0, 2), (0, 3), (1, 2), (1, 3)}
    assert np.all((s >= box[:, 0]) & (s <= box[:, 1]))


@pytest.mark.parametrize("method", list(SimMethod))
def test_zero_steering_is_a_straight_line(method):
    """phi = 0: theta stays, p(t) = p0 + v sin(theta) t, exact for any Runge-Kutta method."""
    system = taxinet((8, 8))
    boxes = np.stack([system.grid.box(k) for k in (0, 9, 63)])
    opts = PipelineOptions(n_sims=20, sim_method=method, sim_step_s=0.25)
    res = simulate(system, lambda x: np.zeros(len(x)), boxes, opts,
                   [np.random.default_rng(k) for k in range(3)])
    p0, th0 = res.start[..., 0], res.start[..., 1]
    assert np.allclose(res.end[..., 1], th0)
    assert np.allclose(res.end[..., 0], p0 + 5.0 * np.sin(np.radians(th0)) * 1.0)
    stages = {SimMethod.EULER: 1, SimMethod.HEUN: 2, SimMethod.RK4: 4}[method]
    assert res.network_calls == 4 * stages


def test_fresh_latents_at_every_call():
    system = taxinet((8, 8))
    seen = []

    def net(x):
        seen.append(x[:, :2].copy())
        return np.zeros(len(x))

    simulate(system, net, system.grid.box(0)[None], PipelineOptions(n_sims=5, sim_step_s=0.5),
             [np.random.default_rng(0)])
    assert len(seen) == 4                                  # 2 steps x 2 Heun stages
    assert all(np.all(np.abs(z) <= 0.8) for z in seen)
    assert not np.allclose(seen[0], seen[1])


def _steering(x):                    # a row-wise controller that uses its latents
    return 3.0 * np.tanh(x[:, 0] + 2.0 * x[:, 2]) - 0.5 * x[:, 3]


def test_sequential_runs_without_a_stop_are_the_one_batch_runs(monkeypatch):
    """With every round unstable the sequential path integrates all n_sims runs in quarters,
    each run with the start state and latents of the one-batch path: the same end points."""
    from reach.engine.abstraction import simulate as sim_mod

    system = taxinet((8, 8))
    boxes = np.stack([system.grid.box(k) for k in (0, 27)])
    one = simulate(system, _steering, boxes, PipelineOptions(n_sims=40),
                   [np.random.default_rng(k) for k in range(2)])
    monkeypatch.setattr(sim_mod, "_hull_stable", lambda *a: False)
    calls = []

    def counted(x):
        calls.append(len(x))
        return _steering(x)
    seq = simulate(system, counted, boxes, PipelineOptions(n_sims=40, sim_stop=0.05),
                   [np.random.default_rng(k) for k in range(2)])
    assert calls == [20] * (4 * 20)              # 4 rounds x 10 steps x 2 Heun stages, 2 cells
    assert np.array_equal(seq.start, one.start)
    for c in range(2):
        assert np.allclose(seq.end[c], one.end[c], rtol=0, atol=1e-12)


def test_sequential_runs_stop_at_a_stable_hull_with_a_prefix(monkeypatch):
    """A stable hull stops a cell after two quarters: its end points are the first half of the
    runs, those of the full sequence; the regression stream after them is the one-batch
    path's (every latent of every run drawn)."""
    from reach.engine.abstraction import simulate as sim_mod

    system = taxinet((8, 8))
    boxes = np.stack([system.grid.box(k) for k in (0, 27)])
    rngs = [np.random.default_rng(k) for k in range(2)]
    one = simulate(system, _steering, boxes, PipelineOptions(n_sims=40), rngs)
    after_one = [r.uniform() for r in rngs]
    monkeypatch.setattr(sim_mod, "_hull_stable", lambda *a: True)
    rngs = [np.random.default_rng(k) for k in range(2)]
    seq = simulate(system, _steering, boxes, PipelineOptions(n_sims=40, sim_stop=0.05), rngs)
    assert [len(e) for e in seq.end] == [20, 20]
    for c in range(2):
        assert np.allclose(seq.end[c], one.end[c][:20], rtol=0, atol=1e-12)
    assert [r.uniform() for r in rngs] == after_one


def test_hull_stability_is_relative_to_the_hull_width():
    from reach.engine.abstraction.simulate import _hull_stable

    hull = np.array([[0.0, 10.0], [-1.0, 1.0]])
    assert _hull_stable(hull, hull + np.array([[0.0, 0.19], [0.0, 0.0]]), 0.02)
    assert not _hull_stable(hull, hull + np.array([[0.0, 0.3], [0.0, 0.0]]), 0.02)
    assert not _hull_stable(hull, hull + np.array([[0.0, 0.0], [-0.05, 0.0]]), 0.02)

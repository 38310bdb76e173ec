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

"""γ, least squares and U: recovery of a known model, U contains every sampled residual."""
from __future__ import annotations

import numpy as np

from reach.algorithms.linearize import fit_linear, gamma_box, linearize_batch, residual_bounds
from reach.systems import taxinet


def test_gamma_is_hull_widened_per_side():
    cell = np.array([[0.0, 1.0], [0.0, 2.0]])
    ends = np.array([[1.5, 1.0], [0.5, -1.0]])
    g = gamma_box(cell, ends, 0.2)
    assert np.allclose(g, [[-0.3, 1.8], [-1.6, 2.6]])     # hull [0,1.5]x[-1,2], +0.2 width


def test_residual_bounds_move_away_from_zero():
    assert np.allclose(residual_bounds(np.array([-1.0, 0.0, 2.0]), 1.1), (-1.1, 2.2))
    lo, hi = residual_bounds(np.array([0.5, 1.0]), 1.1)       # does not contain 0
    assert lo <= 0.5 and hi >= 1.0 and np.isclose(lo, 0.45) and np.isclose(hi, 1.1)
    lo, hi = residual_bounds(np.array([-1.0, -0.5]), 1.1)
    assert lo <= -1.0 and hi >= -0.5


def test_fit_recovers_a_linear_network():
    rng = np.random.default_rng(0)
    s = rng.uniform([-8, 20], [-7, 25], size=(500, 2))
    slope, b, res = fit_linear(s, s @ np.array([2.0, -0.5]) + 3.0)
    assert np.allclose(slope, [2.0, -0.5]) and np.isclose(b, 3.0) and np.max(np.abs(res)) < 1e-9


def test_linearize_batch_covers_samples_and_is_per_cell():
    system = taxinet((8, 8))
    calls = []

    def net(x):                      # phi = 1.5 p - 0.3 theta + 2 + bounded latent noise
        calls.append(len(x))
        p, th = x[:, 2] * 6.36615, x[:, 3] * 17.247995
        return 1.5 * p - 0.3 * th + 2.0 + 0.25 * x[:, 0]

    gammas = np.stack([system.grid.box(3), system.grid.box(40)])
    fits = linearize_batch(system.contract, net, gammas, 400, 1.1,
                           [np.random.default_rng(k) for k in range(2)])
    assert calls == [800]                                   # one batched call for both cells
    for f in fits:
        assert np.allclose(f.slope, [1.5, -0.3], atol=0.05)
        lo, hi = f.residual_bounds
        assert lo <= f.raw_residuals[0] and hi >= f.raw_residuals[1]
        assert -0.25 <= f.raw_residuals[0] and f.raw_residuals[1] <= 0.25

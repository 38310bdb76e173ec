"""γ, least squares and U: recovery of a known model, U contains every sampled residual."""
from __future__ import annotations

import numpy as np

from reach.engine.abstraction.linearize import fit_linear, gamma_box, linearize_batch, residual_bounds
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
    fits, samples = linearize_batch(system.contract, net, gammas, 400, 1.1,
                                    [np.random.default_rng(k) for k in range(2)])
    assert [s.n_new for s in samples] == [400, 400]
    assert calls == [800]                                   # one batched call for both cells
    for f in fits:
        assert np.allclose(f.slope, [1.5, -0.3], atol=0.05)
        lo, hi = f.residual_bounds
        assert lo <= f.raw_residuals[0] and hi >= f.raw_residuals[1]
        assert -0.25 <= f.raw_residuals[0] and f.raw_residuals[1] <= 0.25


def test_retry_reuses_points_and_stays_uniform():
    """A retry over a larger γ keeps the old points inside the old γ, draws the rest outside it,
    and the union is uniform over the new γ (share inside the old γ = volume ratio)."""
    system = taxinet((8, 8))
    evaluated = []

    def net(x):
        evaluated.append(len(x))
        return x[:, 2] + np.sin(3 * x[:, 3]) + 0.1 * x[:, 0]

    rng = np.random.default_rng(3)
    g0 = np.array([[0.0, 1.0], [0.0, 2.0]])
    g1 = np.array([[-0.5, 1.5], [-1.0, 3.0]])                  # volume ratio 2 / 8
    n = 20000
    _, (s0,) = linearize_batch(system.contract, net, g0[None], n, 1.1, [rng])
    fits, (s1,) = linearize_batch(system.contract, net, g1[None], n, 1.1, [rng], [s0])
    assert len(s1.states) == n and s1.n_new < 0.8 * n and evaluated[-1] == s1.n_new
    inside = np.all((s1.states >= g0[:, 0]) & (s1.states <= g0[:, 1]), axis=1)
    assert abs(inside[4:].mean() - 0.25) < 0.015
    assert np.all((s1.states >= g1[:, 0]) & (s1.states <= g1[:, 1]))
    for col in range(2):                                           # uniform marginals in γ1
        u = (s1.states[4:, col] - g1[col, 0]) / (g1[col, 1] - g1[col, 0])
        hist = np.histogram(u, bins=8, range=(0, 1))[0] / len(u)
        assert np.all(np.abs(hist - 1 / 8) < 0.012)
    # the values of reused points are the network's at those points
    assert np.allclose(s1.phi, net(system.contract.network_input(s1.states, s1.latents)))
    lo, hi = fits[0].residual_bounds
    assert lo <= fits[0].raw_residuals[0] and hi >= fits[0].raw_residuals[1]


def _linear_net(calls):
    def net(x):                      # phi = 1.5 p - 0.3 theta + 2 + bounded latent noise
        calls.append(len(x))
        p, th = x[:, 2] * 6.36615, x[:, 3] * 17.247995
        return 1.5 * p - 0.3 * th + 2.0 + 0.25 * x[:, 0]
    return net


def _growing_net(calls):
    def net(x):                      # noise twice as wide each call: a residual range still
        calls.append(len(x))         # growing (extremes still being found) at every round
        return 2.0 ** len(calls) * np.sin(1e4 * x[:, 0] + 1e3 * x[:, 2])
    return net


def test_sequential_regression_is_a_prefix_of_the_full_draw():
    """stop_tol > 0 evaluates a prefix of the very rows the one-call path draws, in eighths,
    the cells of the batch together; a stable fit stops after two eighths, and the fit is the
    least squares over exactly that prefix."""
    system = taxinet((8, 8))
    gammas = np.stack([system.grid.box(3), system.grid.box(40)])
    full_calls, seq_calls = [], []
    _, full = linearize_batch(system.contract, _linear_net(full_calls), gammas, 800, 1.1,
                              [np.random.default_rng(k) for k in range(2)])
    fits, seq = linearize_batch(system.contract, _linear_net(seq_calls), gammas, 800, 1.1,
                                [np.random.default_rng(k) for k in range(2)], stop_tol=0.25)
    assert full_calls == [1600] and seq_calls == [200, 200]      # two rounds of 100 per cell
    for f, s, fit in zip(full, seq, fits):
        assert s.n_new == len(s.states) == 200 and s.n_corners == 4
        assert np.array_equal(s.states, f.states[:200]) and np.array_equal(s.phi, f.phi[:200])
        slope, intercept, _ = fit_linear(s.states, s.phi)
        assert np.array_equal(fit.slope, slope) and fit.intercept == intercept


def test_sequential_regression_runs_on_while_the_residual_range_grows():
    """A residual range that keeps growing never passes the stability test: every row is
    evaluated, and the fit equals the one-call path's bit for bit."""
    system = taxinet((8, 8))
    gammas = np.stack([system.grid.box(3)])
    calls = []
    seq, smp = linearize_batch(system.contract, _growing_net(calls), gammas, 800, 1.1,
                               [np.random.default_rng(0)], stop_tol=0.2)
    assert calls == [100] * 8 and smp[0].n_new == len(smp[0].states) == 800
    slope, intercept, res = fit_linear(smp[0].states, smp[0].phi)
    assert np.array_equal(seq[0].slope, slope) and seq[0].raw_residuals == (res.min(), res.max())


def test_sequential_regression_stops_per_cell_and_retries_keep_the_count():
    """A stable cell stops while an unstable one of the same batch runs on; a retry over a
    larger γ draws as many rows as that cell's first fit took (its old points reused)."""
    system = taxinet((8, 8))
    stable, wild = _linear_net([]), _growing_net([])

    def net(x):                      # cell 0 (theta < 0) sees a constant, cell 63 noise
        out = wild(x)                # that grows every round
        out[x[:, 3] * 17.247995 < 0.0] = 0.0
        return out

    lo_cell, hi_cell = system.grid.box(0), system.grid.box(63)
    gammas = np.stack([lo_cell, hi_cell])
    fits, smp = linearize_batch(system.contract, net, gammas, 800, 1.1,
                                [np.random.default_rng(k) for k in range(2)], stop_tol=0.05)
    assert len(smp[0].states) < 800 and len(smp[1].states) == 800
    grown = np.stack([lo_cell + np.array([[-0.5, 0.5], [-1.0, 1.0]]), hi_cell])
    calls = []

    def counted(x):
        calls.append(len(x))
        return stable(x)
    _, again = linearize_batch(system.contract, counted, grown, 800, 1.1,
                               [np.random.default_rng(5), np.random.default_rng(6)], smp,
                               stop_tol=0.05)
    assert [len(s.states) for s in again] == [len(smp[0].states), 800]
    assert sum(calls) == sum(s.n_new for s in again) < len(smp[0].states) + 800


def test_sequential_regression_waits_for_every_output():
    """m outputs: the fit stops only when every output's fit is stable (one growing output
    keeps the cell sampling); the fit has one row per output."""
    system = taxinet((8, 8))
    gammas = np.stack([system.grid.box(3)])
    lin, grow = _linear_net([]), _growing_net([])
    calls = []

    def two_stable(x):
        calls.append(len(x))
        return np.stack([lin(x), 2.0 * lin(x)], axis=1)
    fits, smp = linearize_batch(system.contract, two_stable, gammas, 800, 1.1,
                                [np.random.default_rng(0)], stop_tol=0.25)
    assert calls == [100, 100] and np.shape(fits[0].slope) == (2, 2)
    fits, smp = linearize_batch(system.contract, lambda x: np.stack([lin(x), grow(x)], axis=1),
                                gammas, 800, 1.1, [np.random.default_rng(0)], stop_tol=0.1)
    assert len(smp[0].states) == 800 and len(fits[0].residual_bounds) == 2

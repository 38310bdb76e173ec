"""The procedural taxiway renderer: shape, determinism, and that states and latents show."""
from __future__ import annotations

import numpy as np

from reach.default_net.renderer import COLS, ROWS, render


def test_shape_and_range() -> None:
    rng = np.random.default_rng(0)
    n = 50
    img = render(rng.uniform(-10, 10, n), rng.uniform(-30, 30, n), rng.uniform(-.8, .8, n),
                 rng.uniform(-.8, .8, n))
    assert img.shape == (n, ROWS, COLS) == (n, 8, 16)
    assert np.all(np.isfinite(img)) and img.min() > -0.2 and img.max() < 1.2


def test_deterministic_and_batch_independent() -> None:
    rng = np.random.default_rng(1)
    args = [rng.uniform(-5, 5, 7) for _ in range(4)]
    a, b = render(*args), render(*args)
    assert np.array_equal(a, b)
    one = render(*[x[3:4] for x in args])
    np.testing.assert_allclose(one[0], a[3], rtol=0, atol=1e-12)


def test_states_and_latents_change_the_image() -> None:
    base = render(0.0, 0.0, 0.0, 0.0)[0]
    for args in ((1.0, 0.0, 0.0, 0.0), (0.0, 3.0, 0.0, 0.0), (0.0, 0.0, 0.5, 0.0),
                 (0.0, 0.0, 0.0, 0.5)):
        assert np.abs(render(*args)[0] - base).max() > 0.01, args


def test_smooth_in_the_state() -> None:
    # A small state step moves pixels a little: the renderer is smooth, not aliased.
    p = np.linspace(-10, 10, 401)
    img = render(p, np.zeros_like(p), np.zeros_like(p), np.zeros_like(p))
    jump = np.abs(np.diff(img, axis=0)).max()
    assert jump < 0.05

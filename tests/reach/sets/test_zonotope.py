"""Zonotopes: box hulls and Girard reduction contain the set (checked on dense samples/vertices)."""
from __future__ import annotations

import numpy as np
import pytest

from reach.sets.zonotope import Zonotope, girard_reduce, rounding_box_of_map


def _random_zonotope(rng: np.random.Generator, n: int, m: int) -> Zonotope:
    return Zonotope(rng.normal(0, 5, n), rng.normal(0, 1, (n, m)) * rng.uniform(0, 2, m))


def _samples(z: Zonotope, rng: np.random.Generator, k: int) -> np.ndarray:
    beta = rng.choice([-1.0, 1.0], size=(k, z.n_generators))       # vertices (extreme points)
    beta[: k // 2] = rng.uniform(-1, 1, (k // 2, z.n_generators))  # and interior points
    return z.center + beta @ z.generators.T


def test_box_contains_every_point_and_is_tight():
    rng = np.random.default_rng(0)
    for _ in range(20):
        z = _random_zonotope(rng, 2, 12)
        b = z.box()
        pts = _samples(z, rng, 2000)
        assert np.all(pts >= b[:, 0]) and np.all(pts <= b[:, 1])
        # the box hull is attained: the extreme β = sign(g_i) reaches each face
        for i in range(2):
            top = z.center[i] + np.abs(z.generators[i]).sum()
            assert b[i, 1] - top < 1e-12 * (1 + abs(top))


@pytest.mark.parametrize("order", [1, 2, 5])
def test_girard_reduction_encloses_the_set(order):
    rng = np.random.default_rng(order)
    for _ in range(10):
        z = _random_zonotope(rng, 2, 30)
        red = z.reduce(order)
        assert red.n_generators <= order * 2
        # every vertex of z must satisfy all halfspaces of red's box-free description: check via
        # support functions in many directions (a zonotope is the intersection of its supports)
        dirs = np.stack([np.cos(t := np.linspace(0, np.pi, 181)), np.sin(t)], axis=1)
        for d in dirs:
            lo_z, hi_z = z.support_bounds(d)
            lo_r, hi_r = red.support_bounds(d)
            assert lo_r <= lo_z + 1e-12 and hi_z - 1e-12 <= hi_r


def test_girard_reduction_encloses_in_3d():
    rng = np.random.default_rng(7)
    z = _random_zonotope(rng, 3, 40)
    red = Zonotope(z.center, girard_reduce(z.generators, 6))
    assert red.n_generators <= 6
    for d in rng.normal(size=(500, 3)):
        lo_z, hi_z = z.support_bounds(d)
        lo_r, hi_r = red.support_bounds(d)
        assert lo_r <= lo_z + 1e-12 and hi_z - 1e-12 <= hi_r


def test_linear_map_minkowski_and_translate():
    rng = np.random.default_rng(3)
    z1, z2 = _random_zonotope(rng, 2, 3), _random_zonotope(rng, 2, 4)
    m = rng.normal(size=(2, 2))
    s = z1.linear_map(m).minkowski_sum(z2).translate(np.array([1.0, -1.0]))
    assert s.n_generators == 7
    b1 = rng.uniform(-1, 1, 3)
    b2 = rng.uniform(-1, 1, 4)
    p = m @ (z1.center + z1.generators @ b1) + z2.center + z2.generators @ b2 + [1.0, -1.0]
    assert s.contains_points_box(p[None])[0]
    err = rounding_box_of_map(m, z1.center, z1.generators)
    assert np.all(err > 0) and np.all(err < 1e-12)


def test_from_box_contains_box_and_containment():
    box = np.array([[0.1, 0.3], [-1e-8, 1e8]])
    z = Zonotope.from_box(box)
    zb = z.box()
    assert np.all(zb[:, 0] <= box[:, 0]) and np.all(zb[:, 1] >= box[:, 1])
    assert z.contained_in_box(np.array([[0.0, 0.4], [-1.0, 2e8]]))
    assert not z.contained_in_box(box * 0.5)


def test_bad_shapes_are_rejected():
    with pytest.raises(ValueError, match="does not fit"):
        Zonotope(np.zeros(2), np.zeros((3, 1)))
    with pytest.raises(ValueError, match="non-finite"):
        Zonotope(np.array([np.inf, 0.0]), np.zeros((2, 1)))
    with pytest.raises(ValueError, match="order must be"):
        Zonotope(np.zeros(2), np.eye(2)).reduce(0)
    with pytest.raises(ValueError, match="lo > hi"):
        Zonotope.from_box(np.array([[1.0, 0.0]]))

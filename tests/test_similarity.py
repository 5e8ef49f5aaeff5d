"""2D similarity (eq. 8-9): exact recovery, inverse, weights, least-squares optimality."""

import numpy as np
import pytest

from usdexpr.core.similarity import (IDENTITY, apply_similarity, compose_similarity, invert_similarity,
                                     similarity)
from usdexpr.errors import GeometryError


def _random_params(rng):
    s = rng.uniform(0.5, 2.0)
    th = rng.uniform(-np.pi, np.pi)
    return (s * np.cos(th), s * np.sin(th), rng.uniform(-50, 50), rng.uniform(-50, 50))


def test_recovers_known_transform_exactly():
    rng = np.random.default_rng(0)
    for _ in range(20):
        p = rng.uniform(0, 600, (30, 2))
        t = _random_params(rng)
        np.testing.assert_allclose(similarity(p, apply_similarity(t, p)), t, rtol=1e-10, atol=1e-8)


def test_inverse_and_compose():
    rng = np.random.default_rng(1)
    t = _random_params(rng)
    p = rng.uniform(0, 100, (10, 2))
    back = apply_similarity(invert_similarity(t), apply_similarity(t, p))
    np.testing.assert_allclose(back, p, atol=1e-10)
    np.testing.assert_allclose(compose_similarity(t, invert_similarity(t)), IDENTITY, atol=1e-12)
    u = _random_params(rng)
    np.testing.assert_allclose(apply_similarity(compose_similarity(t, u), p),
                               apply_similarity(u, apply_similarity(t, p)), atol=1e-9)


def test_least_squares_is_optimal_under_noise():
    rng = np.random.default_rng(2)
    p = rng.uniform(0, 100, (25, 2))
    q = apply_similarity(_random_params(rng), p) + rng.normal(0, 2, p.shape)
    best = similarity(p, q)

    def cost(t):
        return ((apply_similarity(t, p) - q) ** 2).sum()

    c0 = cost(best)
    for _ in range(50):
        assert cost(np.asarray(best) + rng.normal(0, 1e-3, 4)) >= c0


def test_weights_select_points():
    rng = np.random.default_rng(3)
    p = rng.uniform(0, 100, (12, 2))
    t = _random_params(rng)
    q = apply_similarity(t, p)
    q[6:] += rng.normal(0, 20, (6, 2))   # corrupt half; zero weight on them
    w = np.r_[np.ones(6), np.zeros(6)]
    np.testing.assert_allclose(similarity(p, q, weights=w), t, atol=1e-8)


def test_degenerate_inputs_raise():
    p = np.ones((5, 2))
    with pytest.raises(GeometryError):
        similarity(p, p)
    with pytest.raises(GeometryError):
        similarity(np.zeros((3, 2)), np.zeros((4, 2)))
    with pytest.raises(GeometryError):
        invert_similarity((0.0, 0.0, 1.0, 1.0))

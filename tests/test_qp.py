"""Eq. 2 convex-hull projection: exact KKT, simplex feasibility, one-hot on examples."""

import numpy as np
import pytest

from usdexpr import tolerances
from usdexpr.core.qp import ConvexProjector, RegionSolver, convex_weights, kkt_residuals, region_weights
from usdexpr.core.similarity import apply_similarity, similarity
from usdexpr.errors import GeometryError, SolverError


def _cases(seed, count):
    rng = np.random.default_rng(seed)
    for trial in range(count):
        m = int(rng.integers(3, 18))
        d = 2 * int(rng.integers(1, 12))
        Gi = rng.normal(0, 1, (m, d)) * rng.uniform(1, 100) + rng.uniform(-500, 500, d)
        if trial % 5 == 0:
            Gi[-1] = Gi[0]                           # a repeated example
        if trial % 7 == 0:
            Gi[1:3] = Gi[0] + rng.normal(0, 1e-7, (2, d))   # nearly repeated
        if trial % 3 == 0:
            G = rng.dirichlet(np.ones(m)) @ Gi       # inside the hull
        else:
            G = Gi.mean(0) + rng.normal(0, 1, d) * np.abs(Gi - Gi.mean(0)).max() * rng.uniform(0.1, 3)
        yield G, Gi


def test_kkt_conditions_hold_to_tolerance():
    worst = 0.0
    for G, Gi in _cases(0, 300):   # includes m > d + 1 (affinely dependent examples)
        c = convex_weights(G, Gi)
        assert (c >= 0).all()
        assert abs(c.sum() - 1.0) < 1e-12
        r = kkt_residuals(G, Gi, c)
        worst = max(worst, max(r.values()))
    assert worst <= tolerances.KKT_TOL, worst


def test_solution_is_the_closest_hull_point():
    # against random feasible points: none is closer to G than the solution
    rng = np.random.default_rng(1)
    for G, Gi in _cases(1, 40):
        c = convex_weights(G, Gi)
        best = np.sum((G - c @ Gi) ** 2)
        others = rng.dirichlet(np.ones(len(Gi)) * 0.3, 200) @ Gi
        assert (np.sum((G - others) ** 2, axis=1) >= best * (1 - 1e-9) - 1e-9).all()


def test_example_geometry_returns_its_one_hot():
    rng = np.random.default_rng(2)
    Gi = rng.normal(0, 50, (6, 20))                  # affinely independent
    for i in range(6):
        c = convex_weights(Gi[i], Gi)
        np.testing.assert_allclose(c, np.eye(6)[i], atol=1e-9)


def test_hand_solved_triangle():
    Gi = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    np.testing.assert_allclose(convex_weights(np.array([0.25, 0.25]), Gi), [0.5, 0.25, 0.25], atol=1e-12)
    np.testing.assert_allclose(convex_weights(np.array([2.0, 2.0]), Gi), [0.0, 0.5, 0.5], atol=1e-12)
    np.testing.assert_allclose(convex_weights(np.array([-1.0, -3.0]), Gi), [1.0, 0.0, 0.0], atol=1e-12)


def test_translation_and_scale_invariance():
    rng = np.random.default_rng(3)
    Gi = rng.normal(0, 1, (5, 8))
    G = rng.normal(0, 1, 8)
    c1 = convex_weights(G, Gi)
    c2 = convex_weights(1e3 * G + 77.0, 1e3 * Gi + 77.0)
    np.testing.assert_allclose(c1, c2, atol=1e-10)


def test_region_solver_batches_match_single_solves():
    rng = np.random.default_rng(4)
    m, n = 5, 12
    ex = rng.normal(100, 10, (m, n, 2))
    regions = [np.arange(0, 6), np.arange(4, 12), np.array([1, 7, 9])]
    frames = rng.dirichlet(np.ones(m), 4) @ ex.reshape(m, -1)
    frames = frames.reshape(4, n, 2) + rng.normal(0, 1, (4, n, 2))
    batch = region_weights(frames, ex, regions)
    assert batch.shape == (4, 3, m)
    for f in range(4):
        for r, p in enumerate(regions):
            np.testing.assert_allclose(batch[f, r], convex_weights(frames[f][p].ravel(), ex[:, p].reshape(m, -1)),
                                       atol=1e-12)
    single = RegionSolver(ex, regions).solve(frames[0])
    np.testing.assert_array_equal(single, batch[0])


def test_aligned_regions_weigh_shape_alone():
    # with a reference, a region's weights do not change when a similarity moves its points alone,
    # each example's own geometry still gives that example, and the result is eq. 2 on the aligned points
    rng = np.random.default_rng(7)
    m, n = 6, 14
    ref = rng.normal(100, 20, (n, 2))
    ex = ref + rng.normal(0, 4, (m, n, 2))
    regions = [np.arange(0, 7), np.arange(5, 14)]
    solver = RegionSolver(ex, regions, locality=0.5, reference=ref)
    query = rng.dirichlet(np.ones(m)) @ ex.reshape(m, -1)
    query = query.reshape(n, 2) + rng.normal(0, 1, (n, 2))
    base = solver.solve(query)
    moved = query.copy()
    moved[regions[0]] = apply_similarity((0.9 * np.cos(0.3), 0.9 * np.sin(0.3), 40.0, -25.0), query[regions[0]])
    got = solver.solve(moved)
    np.testing.assert_allclose(got[0], base[0], atol=1e-9)
    assert np.abs(got[1] - base[1]).max() > 1e-3                 # region 1 shares points 5 and 6, which moved
    for r, p in enumerate(regions):
        Gi = np.stack([solver.region_geometry(e, r) for e in ex])
        G = solver.region_geometry(query, r)
        np.testing.assert_allclose(similarity(G.reshape(-1, 2), ref[p]), (1.0, 0.0, 0.0, 0.0), atol=1e-9)
        np.testing.assert_allclose(base[r], convex_weights(G, Gi, locality=0.5), atol=1e-12)
        assert max(kkt_residuals(G, Gi, base[r], locality=0.5).values()) <= tolerances.KKT_TOL
    for i in range(m):
        np.testing.assert_allclose(solver.solve(ex[i]), np.tile(np.eye(m)[i], (2, 1)), atol=1e-9)
    with pytest.raises(SolverError, match=r"\(14, 2\)"):
        RegionSolver(ex, regions, reference=ref[:5])
    with pytest.raises(SolverError, match="2D"):
        RegionSolver(np.zeros((m, n, 3)) + rng.normal(0, 1, (m, n, 3)), regions, reference=ref)
    flat = query.copy()
    flat[regions[0]] = flat[0]                                   # a region with all its points in one place
    with pytest.raises(GeometryError, match="region 0"):
        solver.solve(flat)


def test_degenerate_and_bad_inputs():
    same = np.ones((4, 6))
    np.testing.assert_allclose(ConvexProjector(same).weights(np.zeros(6)), np.full(4, 0.25))
    with pytest.raises(SolverError):
        ConvexProjector(np.array([[np.nan, 1.0]]))
    with pytest.raises(SolverError):
        ConvexProjector(np.eye(3)).weights(np.array([np.nan, 0.0, 0.0]))
    with pytest.raises(SolverError):
        RegionSolver(np.zeros((3, 5, 2)), [np.array([0, 9])])


# ---------------------------------------------------------------- locality term

def _objective(G, Gi, c, lam):
    """||G - sum c_i G_i||^2 + lam sum_i d_i c_i^2 with d_i = ||G - G_i||^2 (both terms scale alike)."""
    return float(np.sum((G - c @ Gi) ** 2) + lam * np.sum(np.sum((G - Gi) ** 2, axis=1) * c ** 2))


@pytest.mark.parametrize("lam", [0.05, 0.5, 3.0])
def test_locality_weights_satisfy_their_kkt_conditions_and_minimise_their_objective(lam):
    rng = np.random.default_rng(5)
    worst = 0.0
    for G, Gi in _cases(6, 120):
        c = convex_weights(G, Gi, locality=lam)
        assert (c >= 0).all() and abs(c.sum() - 1.0) < 1e-12
        worst = max(worst, max(kkt_residuals(G, Gi, c, locality=lam).values()))
        best = _objective(G, Gi, c, lam)
        for other in rng.dirichlet(np.ones(len(Gi)) * 0.3, 50):
            assert _objective(G, Gi, other, lam) >= best * (1 - 1e-9) - 1e-9
    assert worst <= tolerances.KKT_TOL, worst
    # and the eq. 2 solution does not satisfy the locality problem's KKT conditions in general
    G, Gi = next(_cases(6, 1))
    assert max(kkt_residuals(G, Gi, convex_weights(G, Gi), locality=lam).values()) > 1e-6


def test_locality_prefers_near_examples_over_far_ones_that_average_to_the_target():
    """The origin is the midpoint of two far examples and of two near ones: eq. 2 cannot tell them apart
    (both pairs reproduce it exactly); with the locality term the weights are in inverse proportion to
    the squared distances (100 and 1), and the fit stays exact."""
    Gi = np.array([[-10.0, 0.0], [10.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
    G = np.zeros(2)
    c = convex_weights(G, Gi, locality=0.5)
    np.testing.assert_allclose(c, np.array([1.0, 1.0, 100.0, 100.0]) / 202.0, atol=1e-9)
    assert np.sum((G - c @ Gi) ** 2) < 1e-18


def test_locality_keeps_an_examples_own_weights_and_is_eq2_at_zero():
    rng = np.random.default_rng(7)
    Gi = rng.normal(0, 50, (6, 20))
    for i in range(6):
        np.testing.assert_allclose(convex_weights(Gi[i], Gi, locality=0.3), np.eye(6)[i], atol=1e-9)
    for G, Gi in _cases(8, 30):
        np.testing.assert_array_equal(convex_weights(G, Gi, locality=0.0), convex_weights(G, Gi))
        # invariant to units, like eq. 2
        np.testing.assert_allclose(convex_weights(G, Gi, 0.2), convex_weights(1e3 * G + 7.0, 1e3 * Gi + 7.0, 0.2),
                                   atol=1e-7)


@pytest.mark.parametrize("bad", [-0.1, float("nan"), float("inf"), "x"])
def test_a_bad_locality_is_refused(bad):
    with pytest.raises(SolverError, match="locality must be a finite number >= 0"):
        ConvexProjector(np.eye(3), locality=bad)

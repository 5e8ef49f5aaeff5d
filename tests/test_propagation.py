"""Hierarchical PCA motion propagation (sec. 10.1) on the ict134 feature sets with synthetic bases."""

import numpy as np
import pytest

from usdexpr.core.model import FeatureBasis
from usdexpr.core.propagation import MotionPropagation, global_pca_fit, infer_points, propagate
from usdexpr.core.similarity import apply_similarity
from usdexpr.errors import SolverError
from usdexpr.io.layouts import load_layout


@pytest.fixture(scope="module")
def layout():
    return load_layout("ict134")


def _modes(layout, count, seed):
    """Smooth displacement fields over the reference shape: low-order polynomials of position."""
    rng = np.random.default_rng(seed)
    ref = layout.reference
    u = (ref - ref.mean(0)) / ref.std(0)
    feats = np.stack([np.ones(len(u)), u[:, 0], u[:, 1], u[:, 0] * u[:, 1], u[:, 0] ** 2, u[:, 1] ** 2,
                      np.sin(2 * u[:, 1]), np.cos(3 * u[:, 0])], 1)
    return np.stack([feats @ rng.normal(0, 3, (feats.shape[1], 2)) for _ in range(count)])   # (count, n, 2)


def _bases(layout, train, n_comp=None):
    out = {}
    for fs in layout.feature_sets:
        x = train[:, fs.points].reshape(len(train), -1)
        mean = x.mean(0)
        _, s, vt = np.linalg.svd(x - mean, full_matrices=False)
        c = int((s > 1e-9 * s[0]).sum()) if n_comp is None else n_comp
        out[fs.name] = FeatureBasis(mean, vt[:c].T.copy(), s[:c] ** 2 / (len(train) - 1))
    return out


@pytest.fixture(scope="module")
def span(layout):
    modes = _modes(layout, 5, 0)
    rng = np.random.default_rng(1)
    train = np.einsum("tk,knd->tnd", rng.normal(0, 1, (40, 5)), modes)
    return modes, _bases(layout, train)


def test_exact_when_all_known_and_in_span(layout, span):
    modes, bases = span
    truth = np.einsum("k,knd->nd", np.random.default_rng(2).normal(0, 1, 5), modes)
    res = propagate(np.arange(layout.n), truth, layout, bases, keep_known=False)
    np.testing.assert_allclose(res.disp, truth, atol=1e-9)
    assert res.history_known_err[0] < 1e-9
    assert res.converged and res.iterations == 2


def test_each_set_processed_at_most_once_per_iteration(layout, span):
    _, bases = span
    T = layout.subsets["track17"]
    res = propagate(T, np.ones((len(T), 2)), layout, bases, max_iter=5, tol=0.0)
    assert res.iterations == 5 and not res.converged
    names = {fs.name for fs in layout.feature_sets}
    for order in res.processed:
        assert len(order) == len(set(order))
        assert set(order) <= names
    # the hierarchy is connected, so every set is reached from the level-0 start
    assert set(res.processed[0]) == names
    assert res.start == "face" and res.processed[0][0] == "face"


def test_partial_known_in_span_converges_towards_truth(layout, span):
    modes, bases = span
    truth = np.einsum("k,knd->nd", np.random.default_rng(3).normal(0, 1, 5), modes)
    T = layout.subsets["track40"]
    res = propagate(T, truth[T], layout, bases, max_iter=200, tol=1e-9, record=True)
    unknown = np.setdiff1d(np.arange(layout.n), T)
    err = [np.linalg.norm(d[unknown] - truth[unknown], axis=1).mean() for d in res.history_disp]
    assert err[-1] < 0.05 * err[0]
    assert res.history_known_err[-1] < 0.05 * res.history_known_err[0]
    # the known-point error never increases: each iteration is a sequence of projections
    assert all(b <= a + 1e-9 for a, b in zip(res.history_known_err, res.history_known_err[1:]))


def test_stop_criterion(layout, span):
    modes, bases = span
    truth = np.einsum("k,knd->nd", np.random.default_rng(4).normal(0, 1, 5), modes)
    T = layout.subsets["track17"]
    loose = propagate(T, truth[T], layout, bases, max_iter=100, tol=1e9)
    assert loose.iterations == 2 and loose.converged
    tight = propagate(T, truth[T], layout, bases, max_iter=1000, tol=1e-3)
    assert tight.converged and tight.history_progress[-1] < 1e-3
    assert all(p >= 1e-3 for p in tight.history_progress[:-1])
    capped = propagate(T, truth[T], layout, bases, max_iter=3, tol=0.0)
    assert capped.iterations == 3 and not capped.converged


def test_known_outside_every_set_is_an_error(layout, span):
    _, bases = span
    # drop every set holding point 130, then ask for it alone
    lay = load_layout("ict134")
    lay.feature_sets = [fs for fs in lay.feature_sets if 130 not in fs.points]
    with pytest.raises(SolverError, match="outside every feature set"):
        propagate(np.array([130]), np.zeros((1, 2)), lay, {k: v for k, v in bases.items()
                                                            if k in {f.name for f in lay.feature_sets}})
    with pytest.raises(SolverError):
        propagate(np.array([0, 0]), np.zeros((2, 2)), layout, bases)
    with pytest.raises(SolverError):
        MotionPropagation(layout, {})


def test_infer_points_removes_the_similarity(layout, span):
    modes, bases = span
    neutral = layout.reference
    T = layout.subsets["track40"]
    head = (1.1 * np.cos(0.15), 1.1 * np.sin(0.15), 20.0, -12.0)
    # neutral expression under a head similarity: recovered exactly, however many iterations
    moved = apply_similarity(head, neutral)
    pts, res, sim = infer_points(T, moved[T], layout, bases, neutral - 0.0 * neutral, max_iter=3)
    np.testing.assert_allclose(sim, head, atol=1e-9)
    zero_mean = {k: type(v)(np.zeros_like(v.mean), v.basis, v.variance) for k, v in bases.items()}
    pts, res, sim = infer_points(T, moved[T], layout, zero_mean, neutral, max_iter=3)
    np.testing.assert_allclose(pts, moved, atol=1e-8)
    # an expression under the same head motion: the known points come back exactly as given
    truth = np.einsum("k,knd->nd", np.random.default_rng(5).normal(0, 0.3, 5), modes)
    full_true = apply_similarity(head, neutral + truth)
    pts, _, _ = infer_points(T, full_true[T], layout, bases, neutral)
    np.testing.assert_array_equal(pts[T], full_true[T])


def test_global_pca_baseline_recovers_in_span(layout, span):
    modes, bases = span
    truth = np.einsum("k,knd->nd", np.random.default_rng(6).normal(0, 1, 5), modes)
    face = layout.feature_sets[0]
    T = layout.subsets["track40"]
    fit = global_pca_fit(T, truth[T], bases[face.name], face.points)
    np.testing.assert_allclose(fit, truth[face.points], atol=1e-8)

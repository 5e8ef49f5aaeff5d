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


def _prior(layout, seed, comps=6):
    from usdexpr.core.pca import fit_basis

    modes = _modes(layout, comps, seed)
    train = np.einsum("tk,knd->tnd", np.random.default_rng(seed + 1).normal(0, 1, (60, comps)), modes)
    return fit_basis(train), modes


def test_prior_fit_is_the_gaussian_conditional_mean(layout):
    from usdexpr.core.propagation import prior_fit

    prior, modes = _prior(layout, 3)
    truth = np.einsum("k,knd->nd", np.random.default_rng(9).normal(0, 1, len(modes)), modes)
    T = np.asarray(layout.subsets["track17"])
    dv = truth[T] + np.random.default_rng(10).normal(0, 0.5, (len(T), 2))
    noise = 0.3
    got = prior_fit(T, dv, prior, noise)
    # the posterior mean in the data space: mean + C_:T (C_TT + noise I)^-1 (dv - mean_T), C = B diag(var) B^T
    C = prior.basis @ np.diag(prior.variance) @ prior.basis.T
    sel = np.stack([2 * T, 2 * T + 1], 1).reshape(-1)
    want = prior.mean + C[:, sel] @ np.linalg.solve(C[np.ix_(sel, sel)] + noise * np.eye(len(sel)),
                                                    dv.reshape(-1) - prior.mean[sel])
    np.testing.assert_allclose(got.reshape(-1), want, atol=1e-8)


def test_local_prior_is_the_conditional_mean_of_the_nearest_expressions(layout):
    """With the training coefficients kept, the fit is the Gaussian of the training expressions weighted by a
    kernel of their distance on the known points (bandwidth: the K-th nearest)."""
    from usdexpr.core.pca import fit_basis, prior_basis
    from usdexpr.core.propagation import prior_fit

    modes = _modes(layout, 6, 13)
    train = np.einsum("tk,knd->tnd", np.random.default_rng(14).normal(0, 1, (60, 6)), modes)
    prior = prior_basis(train, n_components=6)
    np.testing.assert_allclose(prior.mean + prior.samples @ prior.basis.T, train.reshape(60, -1), atol=1e-9)
    T = np.asarray(layout.subsets["track17"])
    dv = np.einsum("k,knd->nd", np.random.default_rng(15).normal(0, 1, 6), modes)[T]
    noise, K = 0.3, 15
    got = prior_fit(T, dv, prior, noise, neighbours=K)
    sel = np.stack([2 * T, 2 * T + 1], 1).reshape(-1)
    X = train.reshape(60, -1)
    d = np.linalg.norm(X[:, sel] - dv.reshape(-1), axis=1)
    w = np.exp(-0.5 * (d / np.sort(d)[K - 1]) ** 2)
    w /= w.sum()
    mu = w @ X
    C = (X - mu).T @ ((X - mu) * w[:, None])                        # the kernel-weighted covariance
    want = mu + C[:, sel] @ np.linalg.solve(C[np.ix_(sel, sel)] + noise * np.eye(len(sel)), dv.reshape(-1) - mu[sel])
    np.testing.assert_allclose(got.reshape(-1), want, atol=1e-8)
    # as many neighbours as expressions, or none kept: the global prior
    glob = prior_fit(T, dv, fit_basis(train, n_components=6), noise)
    np.testing.assert_allclose(prior_fit(T, dv, prior, noise, neighbours=60), glob, atol=1e-12)
    np.testing.assert_allclose(prior_fit(T, dv, prior, noise, neighbours=None), glob, atol=1e-12)
    with pytest.raises(SolverError, match="neighbours must be 2 or more"):
        prior_fit(T, dv, prior, noise, neighbours=1)


def _known_and_unknown_motion(layout, seed):
    """track17 (T), the other points (U), and a random motion of each set alone: u on T, w on U."""
    T = np.asarray(layout.subsets["track17"])
    U = np.setdiff1d(np.arange(layout.n), T)
    rng = np.random.default_rng(seed)
    u = np.zeros((layout.n, 2))
    u[T] = rng.normal(0, 1, (len(T), 2))
    w = np.zeros((layout.n, 2))
    w[U] = rng.normal(0, 1, (len(U), 2))
    return T, U, u, w


def test_local_prior_follows_an_expression_a_global_gaussian_cannot(layout):
    """Unknown points moving with |a| while the known ones move with a: no linear estimate can tell the sign
    apart, the local one can (as a grimace and an open jaw part the lips alike and move the jaw differently)."""
    from usdexpr.core.pca import prior_basis
    from usdexpr.core.propagation import prior_fit

    T, U, u, w = _known_and_unknown_motion(layout, 16)
    a = np.linspace(-1, 1, 201)
    prior = prior_basis(a[:, None, None] * u + np.abs(a)[:, None, None] * w, n_components=2)
    truth = 0.8 * u + 0.8 * w
    err = {k: np.abs(prior_fit(T, truth[T], prior, 1e-3, neighbours=k) - truth)[U].max() for k in (None, 10)}
    assert err[None] > 0.2 * np.abs(w).max()          # the global Gaussian guesses the mean of |a|
    assert err[10] < 0.02 * err[None]


def test_local_prior_is_continuous_where_the_nearest_expressions_change(layout):
    """At a query where the K-th and the (K+1)-th nearest expressions tie, a hard neighbourhood would jump;
    the kernel's estimate does not (no popping in a mapped shot)."""
    from usdexpr.core.pca import prior_basis
    from usdexpr.core.propagation import prior_fit

    T, U, u, w = _known_and_unknown_motion(layout, 17)
    a = np.arange(41) / 20.0                     # from a = 10.5 / 20, the 5th and 6th nearest tie (8 and 13)
    prior = prior_basis(a[:, None, None] * u + np.sin(6 * a)[:, None, None] * w, n_components=2)
    fits = [prior_fit(T, (10.5 / 20 + e) * u[T], prior, 1e-3, neighbours=5) for e in (-1e-7, 1e-7)]
    assert np.abs(fits[0] - fits[1]).max() < 1e-4           # the 5 nearest alone: 2.3e-2
    truth = 10.5 / 20 * u + np.sin(6 * 10.5 / 20) * w
    assert np.abs(fits[0] - truth).max() < 0.02 * np.abs(w).max()


def test_prior_fit_exact_when_all_known_without_noise(layout):
    from usdexpr.core.propagation import prior_fit

    prior, modes = _prior(layout, 4)
    truth = np.einsum("k,knd->nd", np.random.default_rng(11).normal(0, 1, len(modes)), modes)
    T = np.arange(layout.n)
    np.testing.assert_allclose(prior_fit(T, truth, prior, 1e-10), truth, atol=1e-6)
    # from a subset, a shape in the prior's span with little noise is recovered closely
    T = np.asarray(layout.subsets["track40"])
    assert np.abs(prior_fit(T, truth[T], prior, 1e-6) - truth).max() < 1e-2


def test_prior_fit_errors_and_infer_points_dispatch(layout, span):
    from usdexpr.core.propagation import prior_fit

    prior, _ = _prior(layout, 5)
    T = np.asarray(layout.subsets["track17"])
    with pytest.raises(SolverError, match="noise > 0"):
        prior_fit(T, np.zeros((len(T), 2)), prior, 0.0)
    with pytest.raises(SolverError, match=r"\(k, 2\)"):
        prior_fit(T, np.zeros((3, 2)), prior)
    _, bases = span
    neutral = layout.reference
    pts, res, _ = infer_points(T, neutral[T] + 1.0, layout, bases, neutral, inference="prior", prior=prior)
    assert res.start == "prior" and res.iterations >= 1 and np.array_equal(pts[T], neutral[T] + 1.0)
    with pytest.raises(SolverError, match="shape prior"):
        infer_points(T, neutral[T], layout, bases, neutral, inference="prior")
    with pytest.raises(SolverError, match="unknown inference"):
        infer_points(T, neutral[T], layout, bases, neutral, inference="magic")


def test_prior_with_the_head_similarity_is_covariant_and_converges(layout, span):
    """Moving the input by a similarity moves the inferred points by it; the alternation stops by itself."""
    from usdexpr.core.propagation import prior_pose_fit

    prior, modes = _prior(layout, 7)
    _, bases = span
    neutral = layout.reference
    truth = neutral + np.einsum("k,knd->nd", np.random.default_rng(12).normal(0, 1, len(modes)), modes)
    T = np.asarray(layout.subsets["track17"])
    pts, res, sim = infer_points(T, truth[T], layout, bases, neutral, inference="prior", prior=prior, noise=0.3)
    assert res.converged and 1 < res.iterations < 50
    move = (1.1 * np.cos(0.2), 1.1 * np.sin(0.2), 30.0, -12.0)
    moved, _, _ = infer_points(T, apply_similarity(move, truth[T]), layout, bases, neutral, inference="prior",
                               prior=prior, noise=0.3)
    np.testing.assert_allclose(moved, apply_similarity(move, pts), atol=1e-6)
    # one step is the prior fit under the starting similarity (the stable points' one)
    disp, s1, steps, _ = prior_pose_fit(T, truth[T], neutral, prior, sim, max_iter=1)
    assert steps == 1 and np.allclose(s1, sim)


def test_prior_fit_made_once_per_known_set_is_the_per_frame_fit_to_the_bit(layout):
    """PriorFit keeps what the known set fixes; every call equals prior_fit exactly (local and global prior),
    and the Completer makes one per known set."""
    from types import SimpleNamespace

    from usdexpr.core.pca import prior_basis
    from usdexpr.core.propagation import PriorFit, prior_fit
    from usdexpr.pipeline.complete import Completer
    from usdexpr.pipeline.settings import SynthesisSettings

    modes = _modes(layout, 6, 21)
    train = np.einsum("tk,knd->tnd", np.random.default_rng(22).normal(0, 1, (80, 6)), modes)
    prior = prior_basis(train, n_components=6)
    T = np.asarray(layout.subsets["track17"])
    rng = np.random.default_rng(23)
    frames = [np.einsum("k,knd->nd", rng.normal(0, 1, 6), modes)[T] + rng.normal(0, 0.1, (len(T), 2))
              for _ in range(6)]
    for neighbours in (15, None):
        fit = PriorFit(T, prior, 0.3, neighbours)
        for dv in frames:
            assert np.array_equal(fit(dv), prior_fit(T, dv, prior, 0.3, neighbours))
    with pytest.raises(SolverError, match="known displacements must be"):
        PriorFit(T, prior, 0.3)(frames[0][:-1])
    with pytest.raises(SolverError, match="indices in 0"):
        PriorFit(np.array([0, layout.n]), prior, 0.3)

    subject = SimpleNamespace(layout=layout, prior=prior, bases={"x": None})
    comp = Completer(subject, SynthesisSettings(inference="prior", prior_noise=0.3))
    assert comp.inference == "prior"
    got = [comp.displacements(T, dv) for dv in frames]
    assert comp.prior_fit(T) is comp.prior_fit(T.copy())             # one fit for the known set
    for g, dv in zip(got, frames):
        assert np.array_equal(g, prior_fit(T, dv, prior, 0.3))
    other = T[:-2]
    assert np.array_equal(comp.displacements(other, frames[0][:-2]), prior_fit(other, frames[0][:-2], prior, 0.3))

"""The closed-form readout against scikit-learn, and partial_fit against fit."""

from __future__ import annotations

import numpy as np
import pytest

from graspstate.predictor.ridge import (
    RidgeReadout,
    decode_scores,
    encode_states,
    extend_cholesky,
    ridge_dual,
    ridge_dual_factored,
)

sklearn_linear = pytest.importorskip("sklearn.linear_model")


def data(n_samples: int, n_features: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    X = np.tanh(rng.normal(size=(n_samples, n_features)))
    states = rng.integers(0, 3, n_samples)
    return X, states


@pytest.mark.parametrize(("n_samples", "solver"), [(30, "dual"), (200, "primal")])
@pytest.mark.parametrize("encoding", ["ordinal", "onehot"])
def test_matches_sklearn_ridge_with_unpenalised_intercept(n_samples, solver, encoding):
    X, s = data(n_samples, 80)
    ours = RidgeReadout(ridge=0.0045, encoding=encoding).fit(X, s)
    assert ours.solver_ == solver
    ref = sklearn_linear.Ridge(alpha=0.0045, fit_intercept=True, solver="svd").fit(
        X, encode_states(s, encoding))
    np.testing.assert_allclose(ours.coef_, ref.coef_.T.reshape(ours.coef_.shape), atol=1e-8)
    np.testing.assert_allclose(ours.intercept_, np.atleast_1d(ref.intercept_), atol=1e-8)
    np.testing.assert_allclose(ours.decision_function(X), ref.predict(X).reshape(n_samples, -1),
                               atol=1e-8)


@pytest.mark.parametrize("encoding", ["ordinal", "onehot"])
def test_partial_fit_equals_fit_across_the_dual_primal_switch(encoding):
    X, s = data(120, 50, seed=1)
    batch = RidgeReadout(encoding=encoding).fit(X, s)
    inc = RidgeReadout(encoding=encoding)
    for chunk in np.array_split(np.arange(120), 9):
        inc.partial_fit(X[chunk], s[chunk])
    assert inc.solver_ == "primal" and inc.n_samples_seen_ == 120
    np.testing.assert_allclose(inc.coef_, batch.coef_, atol=1e-9)
    np.testing.assert_allclose(inc.intercept_, batch.intercept_, atol=1e-9)


def test_partial_fit_in_dual_regime_equals_fit():
    X, s = data(40, 300, seed=2)
    batch = RidgeReadout().fit(X, s)
    inc = RidgeReadout()
    for chunk in np.array_split(np.arange(40), 3):
        inc.partial_fit(X[chunk], s[chunk])
    assert inc.solver_ == "dual"
    np.testing.assert_allclose(inc.coef_, batch.coef_, atol=1e-9)


def test_extended_cholesky_factor_equals_lapack_on_the_whole_matrix():
    X, _ = data(40, 300, seed=3)
    a = X @ X.T + 0.0045 * np.eye(40)
    factor = None
    for lo, hi in ((0, 13), (13, 26), (26, 40)):
        cross = X[:lo] @ X[lo:hi].T
        block = X[lo:hi] @ X[lo:hi].T + 0.0045 * np.eye(hi - lo)
        factor = extend_cholesky(factor if lo else np.zeros((0, 0)), cross, block)
    np.testing.assert_allclose(factor, np.linalg.cholesky(a), rtol=0, atol=1e-10)
    assert factor.flags.f_contiguous


@pytest.mark.parametrize("encoding", ["ordinal", "onehot"])
def test_bordered_dual_equals_the_centred_dual(encoding):
    X, s = data(40, 300, seed=4)
    Y = encode_states(s, encoding)
    factor = np.linalg.cholesky(X @ X.T + 0.0045 * np.eye(40))
    w, c = ridge_dual_factored(X, Y, np.asfortranarray(factor))
    w_ref, c_ref = ridge_dual(X, Y, 0.0045)
    np.testing.assert_allclose(w, w_ref, atol=1e-10)
    np.testing.assert_allclose(c, c_ref, atol=1e-10)


def test_not_positive_definite_falls_back_to_least_squares():
    # ridge 0 and a repeated trial: X Xᵀ is singular, the factor cannot be extended; the
    # readout is then the minimum-norm least-squares one, as a pseudo-inverse gives it
    X, s = data(20, 300, seed=5)
    inc = RidgeReadout(ridge=0.0).partial_fit(X, s).partial_fit(X, s)
    assert inc.solver_ == "dual" and inc._stats["factored"] is False
    Xa, ya = np.vstack([X, X]), np.r_[s, s].astype(float)
    xc, yc = Xa - Xa.mean(0), ya - ya.mean()
    w = np.linalg.pinv(xc) @ yc
    np.testing.assert_allclose(inc.coef_[:, 0], w, atol=1e-8)
    np.testing.assert_allclose(inc.intercept_[0], ya.mean() - Xa.mean(0) @ w, atol=1e-8)


def test_decoding():
    assert decode_scores(np.array([[-0.7], [0.49], [0.51], [1.6], [7.0]]), "ordinal").tolist() \
        == [0, 0, 1, 2, 2]
    assert decode_scores(np.array([[0.1, 0.7, 0.2], [0.5, 0.1, 0.9]]), "onehot").tolist() \
        == [1, 2]
    with pytest.raises(ValueError):
        encode_states(np.array([0, 3]), "ordinal")
    with pytest.raises(ValueError):
        encode_states(np.array([0, 1]), "binary")


def test_unfitted_and_shape_errors():
    with pytest.raises(RuntimeError):
        RidgeReadout().predict(np.zeros((1, 4)))
    r = RidgeReadout().fit(*data(10, 4))
    with pytest.raises(ValueError):
        r.partial_fit(np.zeros((2, 5)), np.array([0, 1]))
    for ridge in (-1.0, np.inf, np.nan):  # inf made every output NaN
        with pytest.raises(ValueError, match="ridge must be finite and >= 0"):
            RidgeReadout(ridge).fit(*data(10, 4))


def test_partial_fit_refuses_a_loaded_solution_it_cannot_extend():
    X, s = data(30, 40, seed=6)
    fitted = RidgeReadout().fit(X[:20], s[:20])
    loaded = RidgeReadout().set_solution(fitted.coef_, fitted.intercept_, 20)
    np.testing.assert_allclose(loaded.decision_function(X), fitted.decision_function(X))
    with pytest.raises(RuntimeError, match="call fit with all the samples"):
        loaded.partial_fit(X[20:], s[20:])
    assert loaded.fit(X, s).n_samples_seen_ == 30


@pytest.mark.parametrize("encoding", ["ordinal", "onehot"])
def test_non_finite_scores_do_not_decode_to_a_state(encoding):
    # NaN used to become -9223372036854775808 (ordinal) or state 0 (onehot)
    scores = np.array([[0.2, 0.9, 0.1], [np.nan, 0.0, 0.0]])[:, : 1 if encoding == "ordinal"
                                                              else 3]
    with pytest.raises(ValueError, match="not finite"):
        decode_scores(scores, encoding)

"""Reservoir and readout behaviour the other tests left unchecked (found by a mutation audit):
the spectral radius on every path, the less used run options, validation, the readout's
dual/primal boundary and an empty partial_fit."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg
import scipy.sparse as sp

from graspstate.predictor import simd
from graspstate.predictor.esn import EchoStateNetwork, spectral_radius
from graspstate.predictor.ridge import RidgeReadout, encode_states

sklearn_linear = pytest.importorskip("sklearn.linear_model")


def _dominated(n: int, kind: str, seed: int = 0) -> np.ndarray:
    """A random sparse matrix of spectral radius about 0.5 whose largest-magnitude
    eigenvalue is -3 (negative real) or ±3i (a complex pair): neither has the largest real
    part."""
    rng = np.random.default_rng(seed)
    w = rng.standard_normal((n, n)) * (rng.random((n, n)) < 0.2)
    w *= 0.5 / np.max(np.abs(scipy.linalg.eigvals(w)))
    w[:2, :] = 0.0
    w[:, :2] = 0.0
    if kind == "negative":
        w[0, 0] = -3.0
    else:
        w[0, 1], w[1, 0] = 3.0, -3.0
    return w


# n = 40: dense LAPACK; n = 120: ARPACK; n = 300: the AVX-512 perm path where there is one
@pytest.mark.parametrize("n", [40, 120, 300])
@pytest.mark.parametrize("kind", ["negative", "complex"])
def test_spectral_radius_is_the_largest_magnitude_on_every_path(n, kind):
    w = _dominated(n, kind)
    exact = np.max(np.abs(scipy.linalg.eigvals(w)))
    assert exact == pytest.approx(3.0, rel=1e-12)
    rel = 1e-5 if n >= 200 and simd.available() else 1e-8
    assert spectral_radius(sp.csr_array(w)) == pytest.approx(exact, rel=rel)


@pytest.mark.parametrize("n_units", [40, 120])
def test_small_reservoirs_are_scaled_to_the_spectral_radius(n_units):
    # the paper-sized reservoir is checked elsewhere; these take the LAPACK and ARPACK paths
    esn = EchoStateNetwork(n_units=n_units, spectral_radius=0.9)
    rho = np.max(np.abs(scipy.linalg.eigvals(esn.W_.toarray())))
    assert rho == pytest.approx(0.9, rel=1e-8)


@pytest.mark.parametrize("value", [0.0, -0.1, 1.5, np.nan])
def test_input_connectivity_outside_the_unit_interval_is_refused(value):
    with pytest.raises(ValueError, match="input_connectivity must be in"):
        EchoStateNetwork(n_units=30, input_connectivity=value)


@pytest.mark.parametrize("n_units", [2.5, 30.5])
def test_a_fractional_n_units_is_refused(n_units):
    with pytest.raises(ValueError, match="n_units must be a positive integer"):
        EchoStateNetwork(n_units=n_units)


@pytest.mark.parametrize(("dtype", "layout"), [(np.float64, "csr"), (np.float64, "dense"),
                                               (np.float32, "dense"), (np.float32, "auto")])
def test_run_continues_from_a_given_state(dtype, layout):
    esn = EchoStateNetwork(n_units=120, dtype=dtype, layout=layout)
    U = np.random.default_rng(5).random((14, 3))
    full = esn.run(U)
    np.testing.assert_array_equal(esn.run(U[5:], x0=full[4]), full[5:])
    assert not np.allclose(esn.run(U[5:]), full[5:])  # x0 matters


@pytest.mark.parametrize(("dtype", "layout"), [(np.float64, "csr"), (np.float64, "dense"),
                                               (np.float32, "dense"), (np.float32, "csr"),
                                               (np.float32, "auto")])
def test_run_batch_equals_runs_in_every_layout(dtype, layout):
    # W is not symmetric: a dense batch step with W in place of Wᵀ gives other states
    esn = EchoStateNetwork(n_units=120, dtype=dtype, layout=layout)
    U = np.random.default_rng(6).random((3, 14, 3))
    batch = esn.run_batch(U)
    tol = 1e-12 if dtype == np.float64 else 1e-5
    for b in range(3):
        np.testing.assert_allclose(batch[b], esn.run(U[b]), atol=tol)


def test_auto_layout_follows_the_dtype_and_the_cpu():
    assert EchoStateNetwork(n_units=100).layout_ == "csr"
    expected = "perm" if simd.available() else "dense"
    assert EchoStateNetwork(n_units=100, dtype=np.float32).layout_ == expected


def test_a_reservoir_from_matrices_reports_its_connectivity():
    esn = EchoStateNetwork(n_units=100)
    back = EchoStateNetwork.from_matrices(esn.W_, esn.W_in_, esn.bias_, esn.leak_rate)
    assert back.connectivity_ == pytest.approx(esn.W_.nnz / 100**2)
    assert back.connectivity_ == pytest.approx(esn.connectivity_)


def _data(n_samples, n_features, seed=0):
    rng = np.random.default_rng(seed)
    return np.tanh(rng.normal(size=(n_samples, n_features))), rng.integers(0, 3, n_samples)


def test_the_dual_form_is_used_up_to_as_many_samples_as_features():
    """The module doc: the dual form while N <= n, the primal beyond."""
    X, s = _data(41, 40, seed=7)
    for n_samples, solver in ((40, "dual"), (41, "primal")):
        ours = RidgeReadout().fit(X[:n_samples], s[:n_samples])
        assert ours.solver_ == solver
        ref = sklearn_linear.Ridge(alpha=0.0045, solver="svd").fit(
            X[:n_samples], encode_states(s[:n_samples], "ordinal"))
        np.testing.assert_allclose(ours.decision_function(X),
                                   ref.predict(X).reshape(-1, 1), atol=1e-7)


@pytest.mark.parametrize("n_features", [50, 10])  # dual and primal statistics
def test_partial_fit_with_no_samples_changes_nothing(n_features):
    X, s = _data(30, n_features, seed=8)
    empty = RidgeReadout().partial_fit(np.zeros((0, n_features)), np.zeros(0, dtype=np.int64))
    with pytest.raises(RuntimeError, match="not fitted"):  # nothing to solve yet
        empty.predict(X)
    r = RidgeReadout().fit(X[:20], s[:20])
    coef, icpt = r.coef_.copy(), r.intercept_.copy()
    r.partial_fit(np.zeros((0, n_features)), np.zeros(0, dtype=np.int64))
    assert r.n_samples_seen_ == 20
    np.testing.assert_array_equal(r.coef_, coef)
    np.testing.assert_array_equal(r.intercept_, icpt)
    r.partial_fit(X[20:], s[20:])
    batch = RidgeReadout().fit(X, s)
    np.testing.assert_allclose(r.coef_, batch.coef_, atol=1e-9)
    np.testing.assert_allclose(r.intercept_, batch.intercept_, atol=1e-9)


@pytest.mark.parametrize("layout", ["dense", "auto"])
def test_float32_saturates_like_float64_for_large_drives(layout):
    # input scaling 12: |W_in u + b| reaches ~37, far past where the float32 rational tanh
    # must be clamped to stay within its error bound
    U = np.random.default_rng(9).random((14, 3))
    x64 = EchoStateNetwork(n_units=120, input_scaling=12.0).run(U)
    x32 = EchoStateNetwork(n_units=120, input_scaling=12.0, dtype=np.float32,
                           layout=layout).run(U)
    assert np.max(np.abs(x64)) > 0.999  # saturated units
    np.testing.assert_allclose(x32, x64, atol=1e-5)

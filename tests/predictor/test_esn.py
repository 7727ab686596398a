"""The reservoir: equations, initialisation, precisions, batch runs, ReservoirPy equality."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg

from graspstate.predictor.esn import EchoStateNetwork, connectivity_from_sparsity


def naive_states(esn: EchoStateNetwork, U: np.ndarray) -> np.ndarray:
    """x_t = (1-a) x_{t-1} + a tanh(W_in u_t + W x_{t-1} + b), written out densely."""
    W = esn.W_.toarray()
    x = np.zeros(W.shape[0])
    out = []
    for u in U:
        x = (1 - esn.leak_rate) * x + esn.leak_rate * np.tanh(esn.W_in_ @ u + W @ x + esn.bias_)
        out.append(x)
    return np.array(out)


@pytest.fixture(scope="module")
def paper_esn() -> EchoStateNetwork:
    return EchoStateNetwork()


def test_run_follows_the_leaky_update(paper_esn):
    U = np.random.default_rng(1).random((14, 3))
    np.testing.assert_allclose(paper_esn.run(U), naive_states(paper_esn, U), atol=1e-12)


def test_step_in_place_equals_run(paper_esn):
    U = np.random.default_rng(2).random((14, 3))
    x = paper_esn.zero_state()
    states = []
    for u in U:
        paper_esn.step(u, x)
        states.append(x.copy())
    np.testing.assert_array_equal(np.array(states), paper_esn.run(U))


@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_run_batch_equals_runs(dtype):
    esn = EchoStateNetwork(n_units=120, dtype=dtype)
    U = np.random.default_rng(3).random((5, 14, 3))
    batch = esn.run_batch(U)
    assert batch.shape == (5, 14, 120)
    for b in range(5):
        np.testing.assert_allclose(batch[b], esn.run(U[b]), atol=1e-12 if dtype == np.float64
                                   else 1e-5)


def test_float32_within_1e5_of_float64():
    U = np.random.default_rng(4).random((14, 3))
    x64 = EchoStateNetwork(dtype=np.float64).run(U)
    esn32 = EchoStateNetwork(dtype=np.float32)
    assert esn32.run(U).dtype == np.float32
    assert np.max(np.abs(esn32.run(U) - x64)) < 1e-5
    np.testing.assert_array_equal(esn32.W_.toarray(), EchoStateNetwork().W_.toarray())


def test_spectral_radius_and_input_scaling(paper_esn):
    rho = np.max(np.abs(scipy.linalg.eigvals(paper_esn.W_.toarray())))
    assert rho == pytest.approx(0.366, rel=1e-5)
    assert set(np.unique(np.abs(paper_esn.W_in_))) == {0.671}
    assert set(np.unique(np.abs(paper_esn.bias_))) == {1.0}


@pytest.mark.parametrize(("meaning", "density"), [("fraction_zero", 0.184),
                                                  ("connectivity", 0.816)])
def test_both_readings_of_sparsity(meaning, density):
    esn = EchoStateNetwork(n_units=200, sparsity=0.816, sparsity_meaning=meaning)
    assert esn.W_.nnz == round(density * 200 * 200)
    assert connectivity_from_sparsity(0.816, meaning) == pytest.approx(density)
    assert esn.connectivity_ == pytest.approx(density)


def test_seed_reproducible_and_distinct():
    a, b, c = (EchoStateNetwork(n_units=80, seed=s) for s in (5, 5, 6))
    np.testing.assert_array_equal(a.W_.toarray(), b.W_.toarray())
    np.testing.assert_array_equal(a.W_in_, b.W_in_)
    assert not np.array_equal(a.W_.toarray(), c.W_.toarray())


@pytest.mark.parametrize("layout", ["csr", "dense"])
@pytest.mark.parametrize("dtype", [np.float64, np.float32])
def test_layouts_agree(layout, dtype):
    U = np.random.default_rng(7).random((14, 3))
    ref = naive_states(EchoStateNetwork(n_units=150), U)
    esn = EchoStateNetwork(n_units=150, layout=layout, dtype=dtype)
    np.testing.assert_allclose(esn.run(U), ref, atol=1e-12 if dtype == np.float64 else 1e-5)


def test_perm_layout_kernel_and_spectral_radius():
    simd = pytest.importorskip("graspstate.predictor.simd")
    if not simd.available():
        pytest.skip("no AVX-512 on this host")
    esn = EchoStateNetwork(n_units=300, dtype=np.float32, layout="perm")
    layout = simd.build_layout(esn.W_)
    rng = np.random.default_rng(9)
    x = np.zeros(layout.padded_x, dtype=np.float32)
    x[:300] = rng.uniform(-1, 1, 300)
    out = np.zeros(layout.padded_out, dtype=np.float32)
    simd.perm_matvec(layout, x, out)
    np.testing.assert_allclose(out[:300], esn.W_ @ x[:300].astype(np.float64), atol=1e-5)
    U = rng.random((14, 3))
    np.testing.assert_allclose(esn.run(U), naive_states(esn, U), atol=1e-5)
    w = esn.W_
    exact = np.max(np.abs(scipy.linalg.eigvals(w.toarray())))
    assert simd.spectral_radius_perm(w) == pytest.approx(exact, rel=1e-5)


@pytest.mark.parametrize(("layout", "dtype"), [("perm", np.float32), ("dense", np.float32),
                                               ("csr", np.float64)])
def test_run_pair_is_two_runs_bit_for_bit(layout, dtype):
    """Training runs a trial and its finger mirror together (one pass over W per step):
    each result must be exactly what run() gives, which predict and step use."""
    if layout == "perm":
        simd = pytest.importorskip("graspstate.predictor.simd")
        if not simd.available():
            pytest.skip("no AVX-512 on this host")
    esn = EchoStateNetwork(dtype=dtype, layout=layout)
    rng = np.random.default_rng(11)
    U, V = rng.random((14, 3)), rng.random((14, 3))
    xu, xv = esn.run_pair(U, V)
    assert np.array_equal(xu, esn.run(U)) and np.array_equal(xv, esn.run(V))
    assert not np.array_equal(xu, xv)
    # unequal lengths, and the same sequence twice
    xu, xw = esn.run_pair(U, V[:9])
    assert np.array_equal(xu, esn.run(U)) and np.array_equal(xw, esn.run(V[:9]))
    xa, xb = esn.run_pair(U, U)
    assert np.array_equal(xa, xb)
    with pytest.raises(ValueError, match=r"U must have shape \(T, 3\)"):
        esn.run_pair(U, V[:, :2])


@pytest.mark.parametrize("kwargs", [{"leak_rate": 0.0}, {"leak_rate": 1.5},
                                    {"sparsity_meaning": "dense"}, {"n_units": 0},
                                    {"sparsity": 1.0}, {"dtype": np.int32},
                                    {"spectral_radius": np.inf}, {"spectral_radius": np.nan},
                                    {"input_scaling": np.inf}, {"input_scaling": np.nan},
                                    {"bias_scaling": np.inf}, {"bias_scaling": -1.0}])
def test_bad_hyperparameters_raise(kwargs):
    with pytest.raises(ValueError):
        EchoStateNetwork(**{"n_units": 30, **kwargs})


def test_bad_input_shape_raises(paper_esn):
    with pytest.raises(ValueError):
        paper_esn.run(np.zeros((14, 2)))
    with pytest.raises(ValueError):
        paper_esn.run_batch(np.zeros((14, 3)))


def test_states_equal_reservoirpy_given_same_matrices(paper_esn):
    rpy = pytest.importorskip("reservoirpy")
    from reservoirpy.nodes import Reservoir

    assert rpy.__version__.startswith("0.4")
    U = np.random.default_rng(8).random((14, 3))
    node = Reservoir(W=paper_esn.W_.tocsr(), Win=paper_esn.W_in_.copy(),
                     bias=paper_esn.bias_.copy(), lr=paper_esn.leak_rate)
    ref = node.run(U)
    assert np.max(np.abs(paper_esn.run(U) - ref)) <= 1e-9


@pytest.mark.parametrize(("total", "count"), [(1, 1), (49, 15), (49, 0), (400, 399),
                                              (628 * 628, 72567)])
def test_random_positions_are_distinct_sorted_and_exact(total, count):
    from graspstate.predictor.esn import random_positions

    pos = random_positions(total, count, np.random.default_rng(11))
    assert pos.size == count
    assert np.all(np.diff(pos) > 0)
    assert count == 0 or (pos[0] >= 0 and pos[-1] < total)


def test_random_positions_are_uniform():
    """Every position of [0, 20) is picked with probability 5/20 (binomial, 4000 draws)."""
    from graspstate.predictor.esn import random_positions

    hits = np.zeros(20)
    for s in range(4000):
        hits[random_positions(20, 5, np.random.default_rng(s))] += 1
    freq = hits / 4000
    sd = np.sqrt(0.25 * 0.75 / 4000)
    assert np.max(np.abs(freq - 0.25)) < 4.5 * sd
    # pairs are not correlated either: P(0 and 19 both picked) = (5/20)(4/19)
    both = sum(np.isin([0, 19], random_positions(20, 5, np.random.default_rng(s))).all()
               for s in range(4000)) / 4000
    assert both == pytest.approx(5 / 20 * 4 / 19, abs=4.5 * np.sqrt(0.0526 / 4000))


def test_hessenberg_eigvals_equal_lapack_eigvals():
    simd = pytest.importorskip("graspstate.predictor.simd")
    for m in (1, 2, 7, 75, 90):
        h = np.triu(np.random.default_rng(m).standard_normal((m, m)), -1)
        ours = np.sort_complex(simd.hessenberg_eigvals(h))
        ref = np.sort_complex(scipy.linalg.eigvals(h))
        np.testing.assert_allclose(ours, ref, atol=1e-10 * np.max(np.abs(ref)))


def test_run_is_safe_beside_a_step_in_another_thread():
    """The float32 perm run() used the ESN's step buffers: a predict or partial_fit in one
    thread while a control loop stepped in another corrupted both (518 of 600 wrong)."""
    import threading

    esn = EchoStateNetwork(dtype=np.float32).warmup()
    U = np.random.default_rng(12).random((14, 3)).astype(np.float32)
    ref = esn.run(U)
    wrong = []

    def runs():
        wrong.extend(not np.array_equal(esn.run(U), ref) for _ in range(150))

    def steps():
        for _ in range(150):
            x = esn.zero_state()
            for u in U:
                esn.step(u, x)
            wrong.append(not np.array_equal(x, ref[-1]))

    threads = [threading.Thread(target=runs), threading.Thread(target=steps)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert len(wrong) == 300 and not any(wrong)

"""Ridge regression readout in closed form, the intercept not penalised.

With samples X (N, n) and targets Y (N, m), means x̄, ȳ and centred Xc = X − 1x̄ᵀ,
Yc = Y − 1ȳᵀ, the readout minimises ``‖Yc − Xc W‖² + λ‖W‖²``:

- primal form  W = (Xcᵀ Xc + λ I_n)⁻¹ Xcᵀ Yc                     (an n×n solve)
- dual form    W = Xcᵀ (Xc Xcᵀ + λ I_N)⁻¹ Yc                     (an N×N solve)

(the two are equal by the push-through identity), intercept ``c = ȳ − Wᵀx̄``, prediction
``ŷ = Wᵀ x + c``. The dual form is used while N ≤ n (a GSP readout trained on a few
14-step trials has N ≈ 40 ≪ n = 628).

Sufficient statistics for :meth:`RidgeReadout.partial_fit`: in the dual regime the
samples themselves and the lower Cholesky factor L of ``A = X Xᵀ + λ I_N``. The intercept
is then handled by the bordered system instead of centring (centring changes every entry
of the Gram matrix when a sample is added, a bordered factor only grows): with ``w = Xᵀα``,
the optimum satisfies ``A α = Y − 1cᵀ`` and ``1ᵀα = 0``, so

    c = (1ᵀ A⁻¹ Y) / (1ᵀ A⁻¹ 1),    α = A⁻¹ Y − (A⁻¹ 1) cᵀ

(the same W and c as the centred dual form above). Adding k samples X₂ to X₁ extends L
block by block, ``L₂₁ = (L₁₁⁻¹ X₁ X₂ᵀ)ᵀ`` and ``L₂₂ = chol(X₂ X₂ᵀ + λ I_k − L₂₁ L₂₁ᵀ)``, in
O(N² k) instead of refactoring in O(N³). Once N exceeds n the statistics switch to the
primal ones, Σ xxᵀ, Σ xyᵀ, Σ x, Σ y and N, with ``Xcᵀ Xc = Σxxᵀ − N x̄x̄ᵀ`` and
``Xcᵀ Yc = Σxyᵀ − N x̄ȳᵀ``.

Target encodings of the grasp state s ∈ {0, 1, 2}:

- ``ordinal``: y = s (m = 1), the paper's "waveform"; state = clip(round(ŷ), 0, 2);
- ``onehot``: y = e_s (m = 3); state = argmax ŷ.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.linalg

from graspstate.states import N_STATES

ENCODINGS = ("ordinal", "onehot")


def encode_states(states: np.ndarray, encoding: str) -> np.ndarray:
    """Targets (N, m) for integer states (N,)."""
    s = np.asarray(states, dtype=np.int64).ravel()
    if s.size and (s.min() < 0 or s.max() >= N_STATES):
        raise ValueError(f"states must be in 0..{N_STATES - 1}")
    if encoding == "ordinal":
        return s.astype(np.float64)[:, None]
    if encoding == "onehot":
        return np.eye(N_STATES)[s]
    raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")


def decode_scores(scores: np.ndarray, encoding: str) -> np.ndarray:
    """States (N,) from readout outputs (N, m): rounded-and-clipped or argmax.

    Non-finite outputs raise ValueError (NaN would otherwise decode to -2**63, or argmax 0).
    """
    y = np.asarray(scores, dtype=np.float64)
    if not np.isfinite(y).all():
        raise ValueError("readout outputs are not finite (non-finite input features?)")
    if encoding == "ordinal":
        return np.clip(np.rint(y[..., 0]), 0, N_STATES - 1).astype(np.int64)
    if encoding == "onehot":
        return np.argmax(y, axis=-1).astype(np.int64)
    raise ValueError(f"encoding must be one of {ENCODINGS}, got {encoding!r}")


def add_to_diagonal(a: np.ndarray, value: float) -> None:
    """``a += value·I`` in place for a square array, any memory order (a strided flat view:
    no index arrays)."""
    a.flat[:: a.shape[0] + 1] += value


def ridge_dual(X: np.ndarray, Y: np.ndarray, ridge: float) -> tuple[np.ndarray, np.ndarray]:
    """(W, c) by the centred dual form (the fallback when the bordered factor cannot be
    extended, see :func:`ridge_dual_factored`)."""
    n_samples = X.shape[0]
    x_mean = X.sum(axis=0) / n_samples
    y_mean = Y.mean(axis=0)
    g = X @ X.T
    r = g.sum(axis=1) / n_samples
    s = r.sum() / n_samples
    kc = g - r[:, None] - r[None, :] + s
    add_to_diagonal(kc, ridge)
    alpha = _solve_spd(kc, Y - y_mean)
    # (X - x̄)ᵀ α without materialising the centred copy of X
    w = X.T @ alpha - np.outer(x_mean, alpha.sum(axis=0))
    return w, y_mean - x_mean @ w


def extend_cholesky(factor: np.ndarray | None, cross: np.ndarray, block: np.ndarray
                    ) -> np.ndarray | None:
    """Lower Cholesky factor of ``[[A₁₁, B], [Bᵀ, C]]`` from ``factor`` = chol(A₁₁).

    ``cross`` = B (N₁, k), ``block`` = C (k, k); ``factor`` None or (0, 0) starts afresh.
    Returns a Fortran-ordered (N₁ + k, N₁ + k) lower factor, or None when the extended
    matrix is not numerically positive definite (then the caller solves another way).
    """
    n_old, k = cross.shape
    out = np.zeros((n_old + k, n_old + k), order="F")
    if n_old:
        z, info = scipy.linalg.lapack.dtrtrs(factor, cross, lower=1)
        if info != 0:
            return None
        out[:n_old, :n_old] = factor
        out[n_old:, :n_old] = z.T
        block = block - z.T @ z
    l22, info = scipy.linalg.lapack.dpotrf(block, lower=1, clean=1)
    if info != 0:
        return None
    out[n_old:, n_old:] = l22
    return out


def ridge_dual_factored(X: np.ndarray, Y: np.ndarray, factor: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
    """(W, c) by the bordered dual system, ``factor`` = chol(X Xᵀ + λ I) (lower).

    ``c = (1ᵀ A⁻¹ Y) / (1ᵀ A⁻¹ 1)``, ``α = A⁻¹ Y − (A⁻¹ 1) cᵀ``, ``W = Xᵀ α``: equal to
    :func:`ridge_dual`.
    """
    n_samples, m = Y.shape
    rhs = np.empty((n_samples, m + 1), order="F")
    rhs[:, :m] = Y
    rhs[:, m] = 1.0
    sol, info = scipy.linalg.lapack.dpotrs(factor, rhs, lower=1)
    if info != 0:
        raise ValueError(f"dpotrs failed with info = {info}")
    a_y, a_1 = sol[:, :m], sol[:, m]
    c = a_y.sum(axis=0) / a_1.sum()
    alpha = a_y - np.outer(a_1, c)
    return X.T @ alpha, c


def ridge_primal(sxx: np.ndarray, sxy: np.ndarray, sx: np.ndarray, sy: np.ndarray,
                 n_samples: int, ridge: float) -> tuple[np.ndarray, np.ndarray]:
    """(W, c) by the primal form from the sufficient statistics."""
    x_mean = sx / n_samples
    y_mean = sy / n_samples
    a = sxx - n_samples * np.outer(x_mean, x_mean)
    add_to_diagonal(a, ridge)
    w = _solve_spd(a, sxy - n_samples * np.outer(x_mean, y_mean))
    return w, y_mean - x_mean @ w


def _solve_spd(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a⁻¹ b`` for symmetric positive definite ``a`` by Cholesky (``solve(assume_a="pos")``
    also estimates the condition number, which costs as much again at the dual's size)."""
    try:
        return scipy.linalg.cho_solve(scipy.linalg.cho_factor(a, check_finite=False), b,
                                      check_finite=False)
    except np.linalg.LinAlgError:  # ridge = 0 with rank-deficient data
        return scipy.linalg.lstsq(a, b, check_finite=False)[0]


class RidgeReadout:
    """Linear readout trained in closed form (see the module docstring).

    Learned state: ``coef_`` (n, m), ``intercept_`` (m,), ``n_samples_seen_``,
    ``solver_`` ("dual" or "primal", the form used by the last solve).
    """

    def __init__(self, ridge: float = 0.0045, encoding: str = "ordinal") -> None:
        self.ridge = ridge
        self.encoding = encoding

    # ------------------------------------------------------------- training
    def fit(self, X: np.ndarray, states: np.ndarray) -> RidgeReadout:
        """Fit on states X (N, n) and integer targets (N,), forgetting earlier data."""
        self._reset()
        return self.partial_fit(X, states)

    def partial_fit(self, X: np.ndarray, states: np.ndarray) -> RidgeReadout:
        """Add samples to the sufficient statistics and re-solve (equals a batch fit)."""
        X = np.asarray(X, dtype=np.float64)
        Y = encode_states(states, self.encoding)
        if X.ndim != 2 or X.shape[0] != Y.shape[0]:
            raise ValueError(f"X must be (N, n) with N = len(states), got {X.shape}")
        if not 0 <= self.ridge < np.inf:  # NaN fails too
            raise ValueError(f"ridge must be finite and >= 0, got {self.ridge}")
        if getattr(self, "solver_", None) == "loaded":
            raise RuntimeError("this readout holds a loaded solution without its sufficient "
                               "statistics; partial_fit cannot add to it: call fit with all "
                               "the samples")
        if not hasattr(self, "_stats"):
            self._reset()
        if X.shape[0] == 0:
            return self
        st = self._stats
        if st["n_features"] is None:
            st["n_features"] = X.shape[1]
        elif st["n_features"] != X.shape[1]:
            raise ValueError(f"X has {X.shape[1]} columns, the readout was fitted on "
                             f"{st['n_features']}")
        if st["mode"] == "dual" and st["n"] + X.shape[0] <= X.shape[1]:
            self._add_dual(X, Y)
        else:
            if st["mode"] == "dual":
                self._to_primal()
            st["sxx"] += X.T @ X
            st["sxy"] += X.T @ Y
            st["sx"] += X.sum(axis=0)
            st["sy"] += Y.sum(axis=0)
            st["n"] += X.shape[0]
        self._solve()
        return self

    def _reset(self) -> None:
        # dual regime: X, Y are views of the first n rows of buffers grown by doubling,
        # so adding a trial copies only its own rows (not every stored sample again);
        # L is the Cholesky factor of X Xᵀ + λI, None once it could not be extended
        self._stats: dict[str, Any] = {"mode": "dual", "n": 0, "n_features": None,
                                       "X": None, "Y": None, "L": None, "factored": True,
                                       "buffers": None}
        for name in ("coef_", "intercept_", "n_samples_seen_", "solver_"):
            if hasattr(self, name):
                delattr(self, name)

    def _add_dual(self, X: np.ndarray, Y: np.ndarray) -> None:
        st = self._stats
        n_old = st["n"]
        n_new = n_old + X.shape[0]
        bufs = st["buffers"]
        if bufs is None or n_new > bufs[0].shape[0]:
            # room for as many samples again (a few more trials), never past n_features:
            # beyond it the statistics turn primal
            cap = max(n_new, min(2 * n_new, X.shape[1]))
            grown = (np.empty((cap, X.shape[1])), np.empty((cap, Y.shape[1])))
            if bufs is not None:
                grown[0][:n_old] = st["X"]
                grown[1][:n_old] = st["Y"]
            bufs = st["buffers"] = grown
        xb, yb = bufs
        if st["factored"]:
            # cross.T is (n_old, k) and Fortran-ordered, as LAPACK wants it
            cross = X @ xb[:n_old].T
            block = X @ X.T
            add_to_diagonal(block, float(self.ridge))
            st["L"] = extend_cholesky(st["L"], cross.T, block)
            st["factored"] = st["L"] is not None
        xb[n_old:n_new] = X
        yb[n_old:n_new] = Y
        st["X"], st["Y"] = xb[:n_new], yb[:n_new]
        st["n"] = n_new

    def _to_primal(self) -> None:
        st = self._stats
        n_feat = st["n_features"]
        m = 1 if self.encoding == "ordinal" else N_STATES
        X, Y = st["X"], st["Y"]
        st.update(mode="primal", sxx=np.zeros((n_feat, n_feat)), sxy=np.zeros((n_feat, m)),
                  sx=np.zeros(n_feat), sy=np.zeros(m), X=None, Y=None, L=None,
                  factored=False, buffers=None)
        if X is not None:
            st["sxx"] += X.T @ X
            st["sxy"] += X.T @ Y
            st["sx"] += X.sum(axis=0)
            st["sy"] += Y.sum(axis=0)

    def _solve(self) -> None:
        st = self._stats
        if st["mode"] == "dual" and st["factored"]:
            w, c = ridge_dual_factored(st["X"], st["Y"], st["L"])
        elif st["mode"] == "dual":  # not positive definite (ridge 0, repeated samples)
            w, c = ridge_dual(st["X"], st["Y"], float(self.ridge))
        else:
            w, c = ridge_primal(st["sxx"], st["sxy"], st["sx"], st["sy"], st["n"],
                                float(self.ridge))
        self.coef_ = np.ascontiguousarray(w)
        self.intercept_ = np.ascontiguousarray(c)
        self.n_samples_seen_ = int(st["n"])
        self.solver_ = st["mode"]

    # ----------------------------------------------------------- prediction
    def decision_function(self, X: np.ndarray) -> np.ndarray:
        """Raw readout outputs ŷ = Wᵀx + c, shape (N, m)."""
        self._check_fitted()
        return np.asarray(X, dtype=np.float64) @ self.coef_ + self.intercept_

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Grasp states (N,) decoded from the outputs."""
        return decode_scores(self.decision_function(X), self.encoding)

    def _check_fitted(self) -> None:
        if not hasattr(self, "coef_"):
            raise RuntimeError("RidgeReadout is not fitted; call fit first")

    def set_solution(self, coef: np.ndarray, intercept: np.ndarray,
                     n_samples_seen: int) -> RidgeReadout:
        """Install a saved solution. It has no statistics, so ``partial_fit`` raises until
        ``fit`` is called (``GraspStatePredictor`` refits from its stored trials)."""
        self._reset()
        self.coef_ = np.ascontiguousarray(coef, dtype=np.float64)
        self.intercept_ = np.ascontiguousarray(intercept, dtype=np.float64)
        self.n_samples_seen_ = int(n_samples_seen)
        self.solver_ = "loaded"
        return self

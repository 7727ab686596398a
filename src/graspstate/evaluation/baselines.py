"""Memoryless one-step-ahead baselines for the GSP, evaluated on the same folds and pairs.

Both predict the state of step t + 1 from the scaled sensor vector u_t of step t alone (no
reservoir, no history), trained on the pairs (u_t, s_{t+1}) of the training trials:

- :class:`ForceThresholdBaseline`: two thresholds on the grip force,
  ``ŝ = 0 if f < θ₁, 1 if θ₁ ≤ f < θ₂, 2 otherwise``; θ₁ ≤ θ₂ are chosen among the
  midpoints between consecutive distinct training forces (and ±∞) to maximise training
  accuracy, ties going to the pair with the largest margin to the nearest training force,
  then the smallest θ₁, θ₂. This is the "manually define physical thresholds for each object"
  approach of the paper's introduction, learned.
- :class:`LogisticRegressionBaseline`: multinomial logistic regression on u_t,
  ``p(s | u) = softmax(Wᵀu + c)``, minimising ``Σ −log p(s_i | u_i) + ‖W‖²/(2C)`` (intercept
  not penalised; scikit-learn's ``LogisticRegression(C=1.0)`` objective) with L-BFGS; with
  two training classes the binomial model (class 0's logit fixed at 0), as scikit-learn.
  Classes absent from the training data are never predicted.
"""

from __future__ import annotations

import numpy as np
import scipy.optimize
from scipy.special import logsumexp

FORCE_COLUMN = 2


class ForceThresholdBaseline:
    """Two learned force thresholds (see the module docstring). Learned: ``thresholds_``."""

    def __init__(self, force_column: int = FORCE_COLUMN) -> None:
        self.force_column = force_column

    def fit(self, U: np.ndarray, states: np.ndarray) -> ForceThresholdBaseline:
        f = np.asarray(U, dtype=np.float64)[:, self.force_column]
        y = np.asarray(states, dtype=np.int64)
        levels = np.unique(f)
        cands = np.r_[-np.inf, (levels[:-1] + levels[1:]) / 2, np.inf]
        # accuracy for every (θ1, θ2) pair, vectorised: predicted class of each sample
        below1 = f[None, :] < cands[:, None]                    # (C, N)
        correct0 = (below1 & (y == 0)).sum(axis=1)              # class 0 if f < θ1
        correct2 = ((~below1) & (y == 2)).sum(axis=1)           # class 2 if f >= θ2
        in1 = (y == 1)
        n1_below = (below1 & in1).sum(axis=1)                   # class-1 samples with f < θ
        acc = (correct0[:, None] + correct2[None, :]
               + (n1_below[None, :] - n1_below[:, None]))      # (i: θ1, j: θ2)
        i_idx, j_idx = np.meshgrid(np.arange(cands.size), np.arange(cands.size), indexing="ij")
        acc = np.where(j_idx >= i_idx, acc, -1)
        margin = np.minimum(_margin(cands, f)[:, None], _margin(cands, f)[None, :])
        best = np.flatnonzero(acc.ravel() == acc.max())
        pick = best[np.argmax(margin.ravel()[best])]
        i, j = np.unravel_index(pick, acc.shape)
        self.thresholds_ = (float(cands[i]), float(cands[j]))
        return self

    def predict(self, U: np.ndarray) -> np.ndarray:
        f = np.asarray(U, dtype=np.float64)[:, self.force_column]
        t1, t2 = self.thresholds_
        return np.where(f < t1, 0, np.where(f < t2, 1, 2)).astype(np.int64)


def _margin(cands: np.ndarray, f: np.ndarray) -> np.ndarray:
    d = np.abs(cands[:, None] - f[None, :]).min(axis=1)
    return np.where(np.isfinite(cands), d, np.inf)


class LogisticRegressionBaseline:
    """Multinomial logistic regression on u_t. Learned: ``coef_`` (C, d), ``intercept_``
    (C,), ``classes_`` (the training classes)."""

    def __init__(self, C: float = 1.0, max_iter: int = 500, tol: float = 1e-8) -> None:
        self.C = C
        self.max_iter = max_iter
        self.tol = tol

    def fit(self, U: np.ndarray, states: np.ndarray) -> LogisticRegressionBaseline:
        X = np.asarray(U, dtype=np.float64)
        y = np.asarray(states, dtype=np.int64)
        self.classes_ = np.unique(y)
        k, d = self.classes_.size, X.shape[1]
        if k == 1:
            self.coef_ = np.zeros((1, d))
            self.intercept_ = np.zeros(1)
            return self
        onehot = (y[:, None] == self.classes_[None, :]).astype(np.float64)
        lam = 1.0 / self.C
        # two classes: the binomial model (class 0's logit fixed at 0), as scikit-learn fits
        # it; a free softmax pair would be penalised ‖w₀‖² + ‖w₁‖² = ‖w₁ − w₀‖²/2 at the
        # optimum, i.e. regularised half as much
        free = np.arange(1, 2) if k == 2 else np.arange(k)
        m = free.size

        def loss(theta: np.ndarray) -> tuple[float, np.ndarray]:
            w = np.zeros((k, d))
            c = np.zeros(k)
            w[free] = theta[: m * d].reshape(m, d)
            c[free] = theta[m * d:]
            z = X @ w.T + c
            lse = logsumexp(z, axis=1)
            p = np.exp(z - lse[:, None])
            value = float(np.sum(lse - np.sum(onehot * z, axis=1)) + 0.5 * lam * np.sum(w * w))
            g = (p - onehot)[:, free]
            grad_w = g.T @ X + lam * w[free]
            return value, np.r_[grad_w.ravel(), g.sum(axis=0)]

        res = scipy.optimize.minimize(loss, np.zeros(m * d + m), jac=True, method="L-BFGS-B",
                                      options={"maxiter": self.max_iter, "gtol": self.tol,
                                               "ftol": 1e-15})
        self.coef_ = np.zeros((k, d))
        self.intercept_ = np.zeros(k)
        self.coef_[free] = res.x[: m * d].reshape(m, d)
        self.intercept_[free] = res.x[m * d:]
        return self

    def predict_proba(self, U: np.ndarray) -> np.ndarray:
        """p(s | u) over ``classes_``, shape (N, C)."""
        z = np.asarray(U, dtype=np.float64) @ self.coef_.T + self.intercept_
        return np.exp(z - logsumexp(z, axis=1)[:, None])

    def predict(self, U: np.ndarray) -> np.ndarray:
        return self.classes_[np.argmax(self.predict_proba(U), axis=1)].astype(np.int64)


BASELINES = {"force_threshold": ForceThresholdBaseline,
             "logistic_regression": LogisticRegressionBaseline}

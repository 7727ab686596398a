"""Per-step classification metrics over the three grasp states.

- accuracy: fraction of steps where prediction equals truth;
- macro F1: unweighted mean of per-class F1 over the classes present in truth or prediction
  (scikit-learn's ``f1_score(average="macro")`` convention; a class with no true and no
  predicted step is left out, a class with a zero denominator scores 0);
- IoU@Appropriate: ``|T_gt ∩ T_pred| / |T_gt ∪ T_pred|`` over the steps labelled
  appropriate; when neither has an appropriate step the two agree and the score is 1.0.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable

import numpy as np

from graspstate.states import APPROPRIATE, N_STATES


def _labels(y: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(y).ravel()
    if arr.dtype.kind not in "iubf":  # strings ("1") and objects are no states
        raise ValueError(f"{name} must hold integer states, got dtype {arr.dtype}")
    if arr.dtype.kind == "f":
        as_float = arr.astype(np.float64)
        if not np.all(np.isfinite(as_float)) or np.any(as_float != np.rint(as_float)):
            bad = arr[~(np.isfinite(as_float) & (as_float == np.rint(as_float)))][0]
            raise ValueError(f"{name} must hold integer states, got {bad}")
    return arr.astype(np.int64)


def _pair(y_true: np.ndarray, y_pred: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    if np.shape(y_true) != np.shape(y_pred):  # before raveling: (2, 2) is no (4,)
        raise ValueError(f"y_true and y_pred differ in shape: {np.shape(y_true)} != "
                         f"{np.shape(y_pred)}")
    t = _labels(y_true, "y_true")
    p = _labels(y_pred, "y_pred")
    if t.size == 0:
        raise ValueError("metrics need at least one step")
    return t, p


def confusion(y_true: np.ndarray, y_pred: np.ndarray, n_classes: int = N_STATES) -> np.ndarray:
    """Confusion matrix C[i, j] = number of steps with truth i predicted as j (both must be
    states 0..n_classes − 1; accuracy and IoU also take other integers, e.g. −1 for a
    prediction that failed, as wrong)."""
    t, p = _pair(y_true, y_pred)
    for name, arr in (("y_true", t), ("y_pred", p)):
        out = (arr < 0) | (arr >= n_classes)
        if out.any():
            raise ValueError(f"{name} must be states 0..{n_classes - 1}, got {int(arr[out][0])}")
    return np.bincount(t * n_classes + p, minlength=n_classes * n_classes).reshape(
        n_classes, n_classes)


def accuracy(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    t, p = _pair(y_true, y_pred)
    return float(np.mean(t == p))


def failed_as_wrong(y_true: np.ndarray, y_pred: np.ndarray) -> np.ndarray:
    """``y_pred`` with each failed step (a state < 0: no label could be made) replaced by a
    state other than the truth, for :func:`macro_f1`, which takes states only (accuracy and
    IoU count −1 as wrong as it is)."""
    t, p = _pair(y_true, y_pred)
    return np.where(p < 0, (t + 1) % N_STATES, p)


def macro_f1(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    c = confusion(y_true, y_pred)
    tp = np.diag(c).astype(np.float64)
    support_true = c.sum(axis=1)
    support_pred = c.sum(axis=0)
    present = (support_true + support_pred) > 0
    denom = support_true + support_pred
    f1 = np.where(denom > 0, 2 * tp / np.where(denom > 0, denom, 1), 0.0)
    return float(f1[present].mean())


def iou_appropriate(y_true: np.ndarray, y_pred: np.ndarray) -> float:
    t, p = _pair(y_true, y_pred)
    gt = t == APPROPRIATE
    pr = p == APPROPRIATE
    union = np.count_nonzero(gt | pr)
    if union == 0:
        return 1.0
    return float(np.count_nonzero(gt & pr) / union)


def score(y_true: np.ndarray, y_pred: np.ndarray) -> dict[str, float]:
    """The paper's three figures for one sequence (or several concatenated)."""
    return {"accuracy": accuracy(y_true, y_pred), "f1": macro_f1(y_true, y_pred),
            "iou_appropriate": iou_appropriate(y_true, y_pred)}


def mean(values: Iterable[float]) -> float:
    """Arithmetic mean over a correctly rounded sum (``math.fsum``).

    Averages of fold scores are ratios of small integers; a plain running sum can land one
    ulp below the exact value (the mean of 0.8, 0.8, 1, 1 would print as
    0.8999999999999999), which a ``>= 0.9`` check then misreads.
    """
    vals = [float(v) for v in values]
    if not vals:
        raise ValueError("mean of no values")
    return math.fsum(vals) / len(vals)


def wilson_interval(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float]:
    """Wilson score interval for a success rate from ``successes`` of ``n`` trials.

    With ``p = successes / n`` and ``z`` the two-sided normal quantile of ``confidence``::

        centre    = (p + z^2 / 2n) / (1 + z^2 / n)
        halfwidth = z * sqrt(p (1 - p) / n + z^2 / 4n^2) / (1 + z^2 / n)

    It stays inside [0, 1] and is honest for the small counts of the paper's protocols
    (7 of 9 gives about 0.45-0.94). ``n = 0`` gives the uninformative (0, 1). At
    ``successes = 0`` the lower bound is exactly 0 and at ``successes = n`` the upper bound is
    exactly 1, as in exact arithmetic (the float formula can miss them by an ulp).
    """
    for name, value in (("successes", successes), ("n", n)):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise ValueError(f"{name} must be a whole number, got {value!r}")
    if n < 0 or not 0 <= successes <= max(n, 0):
        raise ValueError(f"need 0 <= successes <= n, got successes={successes}, n={n}")
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence must lie in (0, 1), got {confidence}")
    if n == 0:
        return 0.0, 1.0
    from scipy.special import ndtri

    z = float(ndtri(0.5 + confidence / 2.0))
    p = successes / n
    denom = 1.0 + z * z / n
    centre = (p + z * z / (2.0 * n)) / denom
    half = z * np.sqrt(p * (1.0 - p) / n + z * z / (4.0 * n * n)) / denom
    lo = 0.0 if successes == 0 else max(0.0, float(centre - half))
    hi = 1.0 if successes == n else min(1.0, float(centre + half))
    return lo, hi

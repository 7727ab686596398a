import numpy as np
import pytest
from scipy import stats
from sklearn.metrics import accuracy_score, confusion_matrix, f1_score, jaccard_score

from graspstate.metrics import (
    accuracy,
    confusion,
    iou_appropriate,
    macro_f1,
    mean,
    score,
    wilson_interval,
)


@pytest.mark.parametrize("seed", range(40))
def test_metrics_match_scikit_learn_on_random_labels(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(1, 30))
    # Draw from a random subset of classes so absent classes are exercised too.
    classes = rng.choice(3, size=int(rng.integers(1, 4)), replace=False)
    y = rng.choice(classes, n)
    p = rng.integers(0, 3, n) if seed % 2 else rng.choice(classes, n)
    assert accuracy(y, p) == pytest.approx(accuracy_score(y, p))
    assert macro_f1(y, p) == pytest.approx(f1_score(y, p, average="macro", zero_division=0))
    np.testing.assert_array_equal(confusion(y, p), confusion_matrix(y, p, labels=[0, 1, 2]))
    gt, pr = (y == 1), (p == 1)
    if gt.any() or pr.any():
        assert iou_appropriate(y, p) == pytest.approx(jaccard_score(gt, pr))


def test_iou_empty_empty_is_one_and_disjoint_is_zero():
    assert iou_appropriate([0, 2, 2], [0, 0, 2]) == 1.0
    assert iou_appropriate([1, 1, 0], [0, 0, 1]) == 0.0
    assert iou_appropriate([0, 1, 1, 1, 2], [0, 0, 1, 1, 2]) == pytest.approx(2 / 3)


def test_score_keys_and_length_mismatch():
    assert set(score([0, 1, 2], [0, 1, 2])) == {"accuracy", "f1", "iou_appropriate"}
    assert score([0, 1, 2], [0, 1, 2])["f1"] == 1.0
    with pytest.raises(ValueError, match=r"differ in shape: \(2,\) != \(1,\)"):
        accuracy([0, 1], [0])
    with pytest.raises(ValueError, match="at least one step"):
        accuracy([], [])
    # a (2, 2) truth against a (4,) prediction was raveled and scored; strings were numbers
    with pytest.raises(ValueError, match=r"differ in shape: \(2, 2\) != \(4,\)"):
        accuracy([[0, 1], [1, 2]], [0, 1, 1, 2])
    with pytest.raises(ValueError, match="y_true must hold integer states, got dtype <U1"):
        accuracy(["0", "1"], [0, 1])
    with pytest.raises(ValueError, match=r"successes must be a whole number, got 3\.5"):
        wilson_interval(3.5, 9)


@pytest.mark.parametrize("k,n", [(0, 9), (7, 9), (8, 9), (9, 9), (63, 72), (1, 1), (5, 40)])
@pytest.mark.parametrize("confidence", [0.9, 0.95])
def test_wilson_interval_matches_scipy(k, n, confidence):
    ref = stats.binomtest(k, n).proportion_ci(confidence_level=confidence, method="wilson")
    assert wilson_interval(k, n, confidence) == pytest.approx((ref.low, ref.high), abs=1e-12)


def test_wilson_interval_by_hand_and_bad_counts():
    lo, hi = wilson_interval(7, 9)
    assert (round(lo, 3), round(hi, 3)) == (0.453, 0.937)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError, match="successes=10, n=9"):
        wilson_interval(10, 9)
    with pytest.raises(ValueError, match="confidence must lie in"):
        wilson_interval(1, 2, confidence=1.0)


def test_mean_of_fold_scores_is_the_correctly_rounded_one():
    from fractions import Fraction

    folds = [1.0, 1.0, 0.8, 0.8]  # IoUs of four folds, two of them one step off
    assert float(np.mean(folds)) < 0.9  # the running sum lands one ulp low
    assert mean(folds) == float(sum(map(Fraction, folds)) / 4) == 0.9
    rng = np.random.default_rng(0)
    for _ in range(200):
        v = list(rng.integers(1, 14, 4) / 13)
        assert mean(v) == float(sum(map(Fraction, v)) / len(v))
    with pytest.raises(ValueError, match="no values"):
        mean([])


def test_labels_that_are_not_states_are_refused_where_they_would_be_miscounted():
    # as index t * 3 + p, truth 2 / prediction -1 would land in the cell truth 1 / pred 2
    with pytest.raises(ValueError, match=r"y_pred must be states 0\.\.2, got -1"):
        macro_f1([0, 1, 2], [0, 1, -1])
    with pytest.raises(ValueError, match=r"y_true must be states 0\.\.2, got 3"):
        confusion([0, 3], [0, 1])
    with pytest.raises(ValueError, match=r"integer states, got 0\.6"):
        accuracy([0, 1], [0.6, 1.4])
    # a failed prediction (-1) still counts as wrong where no class index is formed
    assert accuracy([0, 1, 2], [0, 1, -1]) == pytest.approx(2 / 3)
    assert accuracy(np.array([0.0, 1.0]), np.array([0, 1])) == 1.0

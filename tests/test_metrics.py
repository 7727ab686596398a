import numpy as np
import pytest
from sklearn.metrics import accuracy_score, confusion_matrix, f1_score, jaccard_score

from graspstate.metrics import accuracy, confusion, iou_appropriate, macro_f1, score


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
    with pytest.raises(ValueError, match="differ in length"):
        accuracy([0, 1], [0])
    with pytest.raises(ValueError, match="at least one step"):
        accuracy([], [])

"""Metric behaviour the other tests left unchecked (found by a mutation audit)."""

import numpy as np
import pytest
from sklearn.metrics import f1_score

from graspstate.metrics import accuracy, failed_as_wrong, macro_f1, wilson_interval


def test_a_failed_step_becomes_a_wrong_state_and_nothing_else_changes():
    t = np.array([0, 1, 2, 0, 1, 2, 0])
    p = np.array([-1, -1, -1, 0, 2, 1, 0])
    q = failed_as_wrong(t, p)
    failed = p < 0
    assert np.all(q[failed] != t[failed]) and np.all((q >= 0) & (q <= 2))
    np.testing.assert_array_equal(q[~failed], p[~failed])
    assert accuracy(t, q) == accuracy(t, p) == pytest.approx(2 / 7)
    assert macro_f1(t, q) == pytest.approx(f1_score(t, q, average="macro", zero_division=0))


@pytest.mark.parametrize("confidence", [0.5, 0.8, 0.9, 0.95, 0.99])
def test_the_wilson_interval_stays_inside_the_unit_interval(confidence):
    # the formula's bounds can land an ulp outside [0, 1] (e.g. 1.0000000000000002 for
    # 2 of 2 at 50 %)
    for n in range(1, 80):
        for k in range(n + 1):
            lo, hi = wilson_interval(k, n, confidence)
            assert 0.0 <= lo <= k / n <= hi <= 1.0, (k, n, lo, hi)
    # all or none: the observed rate is a bound, exactly (the float formula gave
    # 0.9999999999999999 for 7 of 7 at 50 %)
    assert wilson_interval(7, 7, 0.5)[1] == 1.0
    assert wilson_interval(0, 7, 0.5)[0] == 0.0

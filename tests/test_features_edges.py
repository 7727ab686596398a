"""Feature behaviour the other tests left unchecked (found by a mutation audit): the
first-contact thresholds at their documented boundaries and the scaler's edge cases."""

import numpy as np
import pytest

from graspstate.features import FeatureScaler, first_contact_finger


def _steps(left, right):
    left, right = np.asarray(left, float), np.asarray(right, float)
    return np.column_stack([left, right, 0.1 * np.arange(1, left.size + 1)])


def test_the_contact_step_is_the_first_that_reaches_the_level():
    # peak 1000: step 1 (100) reaches 10 % exactly and is the contact step, where the
    # left finger leads; at step 2 neither leads (600 < 1.5 * 500)
    assert first_contact_finger(_steps([0, 100, 600, 1000], [0, 0, 500, 900])) == "left"
    assert first_contact_finger(_steps([0, 0, 500, 900], [0, 100, 600, 1000])) == "right"


def test_a_finger_leads_at_exactly_the_ratio():
    # 300 = 1.5 * 200: "at least ratio times the other's"
    assert first_contact_finger(_steps([0, 300, 1000], [0, 200, 900])) == "left"
    assert first_contact_finger(_steps([0, 200, 900], [0, 300, 1000])) == "right"
    assert first_contact_finger(_steps([0, 299, 1000], [0, 200, 900])) == "both"


def test_a_constant_training_column_maps_every_value_to_zero():
    """The class doc: a column with high_ == low_ maps to 0, whatever is transformed."""
    scaler = FeatureScaler().fit([np.column_stack([np.ones(4), np.arange(4.0), np.ones(4)])])
    u = scaler.transform(np.array([[2.0, 1.5, 0.0], [-3.0, 3.0, 7.0]]))
    np.testing.assert_array_equal(u[:, [0, 2]], 0.0)
    np.testing.assert_allclose(u[:, 1], [0.5, 1.0])


def test_a_scaler_with_a_constant_column_survives_json():
    scaler = FeatureScaler().fit([np.column_stack([np.ones(4), np.arange(4.0), np.zeros(4)])])
    back = FeatureScaler.from_json(scaler.to_json())
    np.testing.assert_array_equal(back.low_, scaler.low_)
    np.testing.assert_array_equal(back.high_, scaler.high_)


@pytest.mark.parametrize(("low", "high"), [([0, 0, 0], [np.inf, 1, 1]),
                                           ([-np.inf, 0, 0], [1, 1, 1]),
                                           ([0, np.nan, 0], [1, 1, 1])])
def test_non_finite_scaler_bounds_are_refused(low, high):
    with pytest.raises(ValueError, match="bounds must be finite with high >= low"):
        FeatureScaler.from_json({"low": low, "high": high})


def test_fitting_the_scaler_on_no_rows_is_refused():
    with pytest.raises(ValueError, match=r"FeatureScaler\.fit needs at least one row"):
        FeatureScaler().fit([np.zeros((0, 3))])

import re

import numpy as np
import pytest

from graspstate.features import (
    FeatureScaler,
    clean_tactile,
    labels_from_times,
    raw_step_features,
    step_last_indices,
    step_times,
    tactile_baseline,
    trial_states,
)
from graspstate.states import APPROPRIATE, EXCESSIVE, SLIDING


def test_labels_follow_the_paper_boundaries_inclusively():
    times = np.array([0.9, 1.0, 1.5, 2.0, 2.1])
    states = labels_from_times(times, t_grasp_s=1.0, t_deform_s=2.0)
    assert states.tolist() == [SLIDING, APPROPRIATE, APPROPRIATE, EXCESSIVE, EXCESSIVE]


def test_clean_tactile_clips_negatives_then_averages():
    z = np.zeros((2, 16))
    z[0, :8] = -100.0
    z[0, 8:] = 32.0
    z[1, :] = 5.0
    np.testing.assert_allclose(clean_tactile(z), [16.0, 5.0])


def test_step_value_is_the_last_sample_of_each_step(make_trial):
    trial = make_trial(samples_per_step=4)
    idx = step_last_indices(trial.step)
    assert idx.tolist() == [4 * k + 3 for k in range(14)]
    np.testing.assert_array_equal(step_times(trial), trial.time_s[idx])
    raw = raw_step_features(trial)
    assert raw.shape == (14, 3)
    np.testing.assert_array_equal(raw[:, 2], trial.force_N[idx])
    baseline = tactile_baseline(trial.tactile, trial.step)
    expected_left = np.clip(trial.tactile[idx, 0, :, 2] - baseline[0, :, 2], 0, None).mean(1)
    np.testing.assert_allclose(raw[:, 0], expected_left)


def test_baseline_is_median_of_first_samples_of_step_zero(make_trial):
    trial = make_trial(samples_per_step=20)
    trial.tactile[:10, 0, 0, 2] = np.arange(10) + 100.0  # median 104.5
    trial.tactile[10:20, 0, 0, 2] = 1e6  # not among the first 10: ignored
    assert tactile_baseline(trial.tactile, trial.step)[0, 0, 2] == pytest.approx(104.5)
    # one component's baseline (what the step features use) is that slice of the full one
    full = tactile_baseline(trial.tactile, trial.step)
    for axis in range(3):
        np.testing.assert_array_equal(tactile_baseline(trial.tactile, trial.step, axis=axis),
                                      full[..., axis])


def test_step_last_indices_of_single_and_empty_steps():
    assert step_last_indices(np.array([0, 0, 1, 2, 2, 2])).tolist() == [1, 2, 5]
    assert step_last_indices(np.array([3])).tolist() == [0]
    assert step_last_indices(np.array([], dtype=np.int64)).tolist() == []


def test_displacement_units_are_used_as_stored(make_trial):
    trial = make_trial(units="displacement")
    raw = raw_step_features(trial)
    idx = step_last_indices(trial.step)
    np.testing.assert_allclose(raw[:, 1], np.clip(trial.tactile[idx, 1, :, 2], 0, None).mean(1))


def test_scaler_is_fitted_on_training_data_and_clips_outside(make_trial):
    train = raw_step_features(make_trial(seed=1))
    scaler = FeatureScaler().fit([train])
    u = scaler.transform(train)
    assert u.min() == 0.0 and u.max() == 1.0
    beyond = scaler.transform(train * 3.0 + 10.0)
    assert beyond.max() == 1.0 and beyond.min() >= 0.0
    restored = FeatureScaler.from_json(scaler.to_json())
    np.testing.assert_array_equal(restored.transform(train), u)
    const = FeatureScaler().fit([np.ones((4, 3))])
    assert np.all(const.transform(np.ones((2, 3))) == 0.0)
    with pytest.raises(RuntimeError, match="not fitted"):
        FeatureScaler().transform(train)


def test_trial_states_use_the_active_annotation(make_trial):
    trial = make_trial(grasp_step=3, deform_step=9)
    states = trial_states(trial)
    assert states.tolist() == [0] * 3 + [1] * 6 + [2] * 5
    assert trial_states(make_trial(annotate=False)) is None


def _steps(left, right):
    left, right = np.asarray(left, float), np.asarray(right, float)
    return np.column_stack([left, right, 0.1 * np.arange(1, left.size + 1)])


def test_first_contact_finger_reads_the_first_touching_step():
    from graspstate.features import first_contact_finger

    # step 1: right 40 < 10 % of the peak 1500, so the contact step is 2: 380 >= 1.5 * 200
    assert first_contact_finger(_steps([0, 0, 200, 900, 1400], [0, 40, 380, 1000, 1500])) == \
        "right"
    assert first_contact_finger(_steps([0, 0, 300, 900, 1400], [0, 40, 380, 1000, 1500])) == \
        "both"           # 380 < 1.5 * 300
    assert first_contact_finger(_steps([0, 0, 600, 900], [0, 0, 300, 1000])) == "left"
    assert first_contact_finger(_steps([0, 400, 900], [0, 450, 1000])) == "both"
    assert first_contact_finger(_steps([0, 0, 0], [0, 0, 0])) is None
    # relative: the same trial in displacement units (counts / 1000) reads the same
    counts = _steps([0, 120, 700, 1300], [0, 500, 1100, 1600])
    scaled = counts.copy()
    scaled[:, :2] /= 1000.0
    assert first_contact_finger(counts) == first_contact_finger(scaled) == "right"
    assert first_contact_finger(counts, ratio=5.0) == "both"


def test_features_of_real_xela_recordings_follow_the_documented_recipe(xela_sample_dir):
    """Baseline = median of step 0's first 10 samples; z below it clipped to 0; mean of 16."""
    from graspstate.data.xela import read_episode_rate, xela_trial

    for ep in sorted(p for p in xela_sample_dir.iterdir() if p.is_dir()):
        trial = xela_trial(ep / "xela_sensor1.csv", ep / "xela_sensor2.csv", object="box",
                           trial_id=ep.name, rate_hz=read_episode_rate(ep / "meta_data.csv"),
                           commanded_ramp=True)
        z = trial.tactile[..., 2]
        idx = step_last_indices(trial.step)
        base = np.median(z[:10], axis=0)  # step 0 has more than 10 samples in each
        assert np.count_nonzero(trial.step == 0) > 10
        disp = z[idx] - base
        assert (disp < 0).any()  # real drift below rest: clipping matters here
        expected = np.maximum(disp, 0.0).sum(axis=-1) / 16
        np.testing.assert_allclose(raw_step_features(trial)[:, :2], expected, rtol=1e-12)


@pytest.mark.parametrize("shape", [(6,), (2, 4), (2, 3, 1)])
def test_the_scaler_takes_rows_of_three_features_only(shape):
    # a (6,) array was read as two rows; (2, 4) failed inside numpy's reshape
    from graspstate.features import FeatureScaler

    with pytest.raises(ValueError, match=r"features must be rows of tactile_left, "
                                         r"tactile_right, force_N: shape \(K, 3\) or \(3,\); "
                                         rf"got shape {re.escape(str(shape))}"):
        FeatureScaler().fit([np.zeros(shape)])
    assert FeatureScaler().fit([np.ones(3), np.zeros((2, 3))]).high_.tolist() == [1, 1, 1]

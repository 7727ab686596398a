"""The labels are not a function of force: a per-object force threshold cannot label every
boundary step of every trial, while the tactile features order them (issue 3)."""

from __future__ import annotations

import numpy as np

from graspstate.data.trial import Trial
from graspstate.features import raw_step_features, trial_states
from graspstate.states import APPROPRIATE, EXCESSIVE, SLIDING


def best_threshold_accuracy(x: np.ndarray, y: np.ndarray) -> float:
    """Best accuracy of any rule ``x >= t`` (or ``x < t``) for binary labels ``y``."""
    xs = np.unique(x)
    cuts = np.r_[xs[0] - 1.0, (xs[1:] + xs[:-1]) / 2.0, xs[-1] + 1.0]
    return max(max(np.mean((x >= t) == y), np.mean((x < t) == y)) for t in cuts)


def boundary_steps(trials: list[Trial], lower: int, upper: int) -> tuple[np.ndarray, np.ndarray]:
    """Features (n, 3) and labels (is-upper) of the last `lower` and first `upper` step of
    every trial."""
    rows, labels = [], []
    for t in trials:
        f, s = raw_step_features(t), trial_states(t)
        assert s is not None
        for i, is_upper in ((np.flatnonzero(s == lower)[-1], False),
                            (np.flatnonzero(s == upper)[0], True)):
            rows.append(f[i])
            labels.append(is_upper)
    return np.array(rows), np.array(labels)


def test_no_force_threshold_labels_every_boundary(paper_trials: dict[str, list[Trial]]) -> None:
    for obj, trials in paper_trials.items():
        xg, yg = boundary_steps(trials, SLIDING, APPROPRIATE)
        xd, yd = boundary_steps(trials, APPROPRIATE, EXCESSIVE)
        acc_grasp = best_threshold_accuracy(xg[:, 2], yg)
        acc_deform = best_threshold_accuracy(xd[:, 2], yd)
        assert min(acc_grasp, acc_deform) < 1.0, (obj, acc_grasp, acc_deform)
        # and the commanded force, which the labels would follow if they were force bands,
        # is identical at a step where two trials disagree
        states = np.array([trial_states(t) for t in trials])
        assert any(len(set(states[:, k])) > 1 for k in range(states.shape[1])), obj


def _conflicting_pairs(paper_trials: dict[str, list[Trial]], lower: int, upper: int,
                       lag: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """(features of the trial already in `upper`, of the trial still in `lower`) at the same
    step of the same object, read ``lag`` steps earlier (``lag=1``: the step before, what a
    one-step-ahead predictor sees)."""
    pairs = []
    for trials in paper_trials.values():
        feats = [raw_step_features(t) for t in trials]
        states = [trial_states(t) for t in trials]
        for a in range(len(trials)):
            for b in range(len(trials)):
                for k in range(lag, feats[a].shape[0]):
                    if states[a][k] == upper and states[b][k] == lower:
                        pairs.append((feats[a][k - lag], feats[b][k - lag]))
    return pairs


def test_tactile_features_carry_the_difference(paper_trials: dict[str, list[Trial]]) -> None:
    """Where two trials of an object disagree at the same force step, the tactile features
    order them and the measured force does not: the trial already grasped had the larger
    reading on its weaker finger one step earlier (its far finger's patch had reached the
    pad's edges, the skin dome then flattened); the trial already deformed has the larger
    mean tactile reading (its yielded surface flattened under the pads and collapsed) at that
    step and the step before."""
    grasp_now = _conflicting_pairs(paper_trials, SLIDING, APPROPRIATE)
    grasp_before = _conflicting_pairs(paper_trials, SLIDING, APPROPRIATE, lag=1)
    deform_now = _conflicting_pairs(paper_trials, APPROPRIATE, EXCESSIVE)
    deform_before = _conflicting_pairs(paper_trials, APPROPRIATE, EXCESSIVE, lag=1)
    assert len(grasp_now) >= 6 and len(deform_now) >= 8
    tactile_g = np.mean([min(a[0], a[1]) > min(b[0], b[1]) for a, b in grasp_before])
    force_g = np.mean([a[2] > b[2] for a, b in grasp_now])
    assert tactile_g >= 0.8 and tactile_g >= force_g + 0.4, (tactile_g, force_g)
    for pairs in (deform_now, deform_before):
        tactile_d = np.mean([a[0] + a[1] > b[0] + b[1] for a, b in pairs])
        force_d = np.mean([a[2] > b[2] for a, b in deform_now])
        assert tactile_d >= 0.9 and tactile_d >= force_d + 0.3, (tactile_d, force_d)

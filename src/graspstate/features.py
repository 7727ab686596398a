"""From a trial's samples to the GSP's input u_t and the state labels (paper §III-A).

Per fingertip: z displacement, negative values clipped to 0, mean over the 16 taxels; with
the grip force this gives the raw feature row ``[left, right, force_N]``. One row per force
step: a step's value is its *last* sample (the settled reading) and the step's time is that
sample's time. Scaling to [0, 1] is a :class:`FeatureScaler` fitted on training trials only
and applied unchanged (clipped) at prediction time, so the features stay causal.

Displacement from ``raw_counts``: ``d = raw - baseline`` per taxel and axis, where the
baseline is the median of the first ``BASELINE_SAMPLES`` samples of step 0 (all of step 0 if
it is shorter). The result can be negative (sensor drift below rest), which the clipping step
removes.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from graspstate.data.trial import Annotation, Trial, step_last_indices
from graspstate.states import APPROPRIATE, EXCESSIVE, SLIDING

BASELINE_SAMPLES = 10
N_FEATURES = 3
FEATURE_NAMES = ("tactile_left", "tactile_right", "force_N")


def tactile_baseline(tactile: np.ndarray, step: np.ndarray,
                     n_samples: int = BASELINE_SAMPLES, axis: int | None = None) -> np.ndarray:
    """Per-taxel rest reading (2, 16, 3): median of the first samples of step 0.

    ``axis`` (0, 1 or 2 for x, y, z): that component's baseline only, (2, 16), the same
    values as ``tactile_baseline(...)[..., axis]`` for a third of the work.
    """
    first = np.flatnonzero(step == 0)[:n_samples]
    if first.size == 0:
        raise ValueError("no sample of step 0 to take a baseline from")
    return np.median(tactile[first] if axis is None else tactile[first, :, :, axis], axis=0)


def tactile_displacement(trial: Trial) -> np.ndarray:
    """Displacement (N, 2, 16, 3): raw counts minus the baseline, or the stored values."""
    if trial.tactile_units == "displacement":
        return trial.tactile
    return trial.tactile - tactile_baseline(trial.tactile, trial.step)


def clean_tactile(displacement_z: np.ndarray) -> np.ndarray:
    """Paper's cleaning of z (..., 2, 16) -> (..., 2): clip negatives to 0, mean of 16 taxels."""
    return np.clip(displacement_z, 0.0, None).mean(axis=-1)


def step_times(trial: Trial) -> np.ndarray:
    """Time (s) of each step: the time of its last sample."""
    return trial.time_s[step_last_indices(trial.step)]


def raw_step_features(trial: Trial) -> np.ndarray:
    """Unscaled features (K, 3) per step: cleaned left and right z, and measured force."""
    idx = step_last_indices(trial.step)
    if trial.tactile_units == "displacement":
        disp_z = trial.tactile[idx, :, :, 2]
    else:  # as tactile_displacement, at the steps' last samples only
        disp_z = trial.tactile[idx, :, :, 2] - tactile_baseline(trial.tactile, trial.step,
                                                                axis=2)
    return np.column_stack([clean_tactile(disp_z), trial.force_N[idx]])


def labels_from_times(times: np.ndarray, t_grasp_s: float, t_deform_s: float) -> np.ndarray:
    """Sliding t < t_grasp, appropriate t_grasp <= t < t_deform, excessive t >= t_deform."""
    times = np.asarray(times, dtype=np.float64)
    out = np.full(times.shape, APPROPRIATE, dtype=np.int64)
    out[times < t_grasp_s] = SLIDING
    out[times >= t_deform_s] = EXCESSIVE
    return out


def trial_states(trial: Trial, annotation: Annotation | None = None) -> np.ndarray | None:
    """Per-step states from ``annotation`` (default: the trial's active one), or None."""
    ann = annotation if annotation is not None else trial.active_annotation
    if ann is None:
        return None
    return labels_from_times(step_times(trial), ann.t_grasp_s, ann.t_deform_s)


FIRST_CONTACT_LEVEL = 0.1   # share of the trial's peak tactile value that counts as touching
FIRST_CONTACT_RATIO = 1.5   # one finger leads when its value is this many times the other's


def first_contact_finger(raw: np.ndarray, level: float = FIRST_CONTACT_LEVEL,
                         ratio: float = FIRST_CONTACT_RATIO) -> str | None:
    """Which fingertip touched first in unscaled step features (K, 3): ``"left"``,
    ``"right"``, ``"both"`` or None (no contact).

    The contact step is the first whose larger tactile value reaches ``level`` times the
    trial's peak tactile value; a finger leads there if its value is at least ``ratio``
    times the other's. Relative, so it reads raw counts and displacements alike.
    """
    tactile = np.asarray(raw, dtype=np.float64).reshape(-1, N_FEATURES)[:, :2]
    peak = float(tactile.max()) if tactile.size else 0.0
    if not np.isfinite(peak) or peak <= 0.0:
        return None
    left, right = tactile[int(np.argmax(tactile.max(axis=1) >= level * peak))]
    if left >= ratio * right:
        return "left"
    if right >= ratio * left:
        return "right"
    return "both"


def _feature_rows(features: np.ndarray) -> np.ndarray:
    """``features`` as rows (K, 3): a (K, 3) array or one (3,) row; other shapes (a (6,)
    array was read as two rows) are a ValueError naming the shape."""
    arr = np.asarray(features, dtype=np.float64)
    if arr.shape == (N_FEATURES,):
        return arr.reshape(1, N_FEATURES)
    if arr.ndim != 2 or arr.shape[1] != N_FEATURES:
        raise ValueError(f"features must be rows of {', '.join(FEATURE_NAMES)}: shape "
                         f"(K, {N_FEATURES}) or ({N_FEATURES},); got shape {arr.shape}")
    return arr


@dataclass
class FeatureScaler:
    """Min-max scaling to [0, 1] with bounds learned on training data, clipped outside.

    ``u = clip((x - low_) / (high_ - low_), 0, 1)``; a column with ``high_ == low_`` maps to 0.
    """

    low_: np.ndarray | None = None
    high_: np.ndarray | None = None

    def fit(self, features: Iterable[np.ndarray]) -> FeatureScaler:
        """Bounds over every row of ``features``: arrays of rows (K, 3), or single rows (3,).
        """
        stacked = np.vstack([_feature_rows(f) for f in features])
        if stacked.shape[0] == 0:
            raise ValueError("FeatureScaler.fit needs at least one row")
        self.low_ = stacked.min(axis=0)
        self.high_ = stacked.max(axis=0)
        return self

    def transform(self, features: np.ndarray) -> np.ndarray:
        if self.low_ is None or self.high_ is None:
            raise RuntimeError("FeatureScaler is not fitted; call fit first")
        x = np.asarray(features, dtype=np.float64)
        span = self.high_ - self.low_
        safe = np.where(span > 0, span, 1.0)
        return np.where(span > 0, np.clip((x - self.low_) / safe, 0.0, 1.0), 0.0)

    def to_json(self) -> dict[str, Any]:
        if self.low_ is None or self.high_ is None:
            raise RuntimeError("FeatureScaler is not fitted")
        return {"low": self.low_.tolist(), "high": self.high_.tolist(),
                "names": list(FEATURE_NAMES)}

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> FeatureScaler:
        """From :meth:`to_json`; ValueError unless both bounds are N_FEATURES finite numbers
        with ``high >= low``."""
        low = np.asarray(obj["low"], dtype=np.float64)
        high = np.asarray(obj["high"], dtype=np.float64)
        if low.shape != (N_FEATURES,) or high.shape != (N_FEATURES,):
            raise ValueError(f"low and high must have {N_FEATURES} values, got "
                             f"{low.shape} and {high.shape}")
        if not (np.all(np.isfinite(low)) and np.all(np.isfinite(high))
                and np.all(high >= low)):
            raise ValueError(f"bounds must be finite with high >= low, got {low.tolist()} "
                             f"and {high.tolist()}")
        return cls(low, high)


def fit_scaler(trials: Sequence[Trial]) -> FeatureScaler:
    return FeatureScaler().fit(raw_step_features(t) for t in trials)

"""Small hand-made robot pieces for controller tests (not the simulator)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from graspstate.control.force_adjuster import ForceAdjuster
from graspstate.features import FeatureScaler, step_times
from graspstate.states import APPROPRIATE, EXCESSIVE, SLIDING


class ManualClock:
    def __init__(self) -> None:
        self.t = 0.0

    def now(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(0.0, seconds)


@dataclass
class SpringObject:
    """z counts rise linearly with the force past contact; the gripper follows its command."""

    contact_N: float = 0.3
    counts_per_N: float = 800.0
    seed: int = 0
    commanded: list[float] = field(default_factory=list)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)
        self.force = 0.0
        self.rest = 30000.0 + self.rng.normal(0, 50, (2, 16, 3))

    # Gripper
    def apply_force(self, newtons: float) -> None:
        self.commanded.append(float(newtons))
        self.force = float(newtons)

    def read_force(self) -> float:
        return self.force + float(self.rng.normal(0, 0.003))

    # TactileSensor
    def read(self) -> np.ndarray:
        out = self.rest + self.rng.normal(0, 3, (2, 16, 3))
        out[:, :, 2] += max(self.force - self.contact_N, 0.0) * self.counts_per_N
        return out


class ThresholdPredictor:
    """Predicts the next state from the scaled force only: thresholds in scaled units."""

    def __init__(self, grasp_u: float, deform_u: float, scaler: FeatureScaler) -> None:
        self.grasp_u, self.deform_u = grasp_u, deform_u
        self._scaler = scaler
        self.inputs: list[np.ndarray] = []
        self.used: list[str] = []
        self.resets = 0

    def use(self, object_name: str) -> ThresholdPredictor:
        self.used.append(object_name)
        return self

    def reset(self) -> ThresholdPredictor:
        self.resets += 1
        self.inputs.clear()
        return self

    def scaler(self, object_name: str) -> FeatureScaler:
        return self._scaler

    def step(self, u_t: np.ndarray) -> tuple[int, np.ndarray]:
        self.inputs.append(np.array(u_t))
        nxt = u_t[2] + 0.1 / 1.3  # one 0.1 N step ahead in scaled units (0.1..1.4 -> 0..1)
        state = SLIDING if nxt < self.grasp_u else APPROPRIATE if nxt < self.deform_u \
            else EXCESSIVE
        scores = np.zeros(3)
        scores[state] = 1.0
        return state, scores


def force_scaler() -> FeatureScaler:
    return FeatureScaler(np.array([0.0, 0.0, 0.1]), np.array([1000.0, 1000.0, 1.4]))


def with_ground_truth(trial, seed: int, gt_grasp_step: int, gt_deform_step: int,
                      success: bool):
    """Simulator-like ground truth on a closed-loop trial: the boundaries half a step before
    the given steps (None when the ramp never reached them), and the transport outcome."""
    times = step_times(trial)

    def t_at(k: int) -> float | None:
        return float(times[k] - 0.05) if k < times.size else None

    trial.extra["ground_truth"] = {"t_grasp_s": t_at(gt_grasp_step),
                                   "t_deform_s": t_at(gt_deform_step), "seed": seed}
    trial.extra["transport"] = {"success": success}
    return trial


def scaled_force(f: float) -> float:
    """A force in N as the fakes' scaled u_t force (0.1 N -> 0, 1.4 N -> 1)."""
    return (f - 0.1) / 1.3


def run_ramp(obj: SpringObject, predictor: ThresholdPredictor, *, sensor=None, gripper=None,
             camera=None, clock=None, **kw):
    """One ramp of 4 samples per 0.4 s step on the fakes (``obj`` as gripper and sensor
    unless given), on a manual clock unless given."""
    adjuster = ForceAdjuster(samples_per_step=4, step_duration_s=0.4, **kw)
    return adjuster.run(predictor, "sponge", gripper or obj, sensor or obj, camera=camera,
                        clock=clock or ManualClock())

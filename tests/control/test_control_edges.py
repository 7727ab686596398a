"""Decisions of the force adjuster and the stability report that no other test pinned down
(found by a mutation audit: each test fails on a small plausible bug in the code)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from graspstate.control import force_adjuster
from graspstate.control.force_adjuster import (
    ACTUATOR_FAULT,
    CLOCK_FAULT,
    FORCE_STUCK,
    PREDICTOR_FAULT,
    REACHED_MAXIMUM,
    SENSOR_TIMEOUT,
    ForceAdjuster,
    force_ladder,
    held_step_duration,
)
from graspstate.data.trial import Annotation, Trial
from graspstate.evaluation.stability import (
    _first,
    ground_truth_states,
    next_step_truth,
    sim_adjuster,
    stability_report,
)
from graspstate.features import step_times
from graspstate.sim import get_object
from graspstate.states import APPROPRIATE, EXCESSIVE, SLIDING

from .fakes import (
    ManualClock,
    SpringObject,
    ThresholdPredictor,
    force_scaler,
    run_ramp,
    scaled_force,
    with_ground_truth,
)


# ------------------------------------------------------------------ the ladder
@pytest.mark.parametrize("steps", [[0.1, 0.1, 0.2], [0.1, 0.2, 0.2, 0.3], [0.0, 0.1, 0.2],
                                   [-0.1, 0.1, 0.2]],
                         ids=["repeated first", "repeated later", "zero", "negative"])
def test_a_ladder_with_a_repeated_or_non_positive_step_is_refused(steps) -> None:
    with pytest.raises(ValueError, match="positive and strictly increasing"):
        force_ladder(steps, 1.4)


def test_every_command_is_checked_against_the_maximum_even_if_the_ladder_was_not_cut(
        monkeypatch: pytest.MonkeyPatch) -> None:
    """The ladder is cut at the maximum, and every command is checked again before it
    leaves: a ladder that (by a bug) still holds 1.5 N never sends it."""
    monkeypatch.setattr(force_adjuster, "force_ladder", lambda steps, top: (0.1, 0.2, 1.5))
    obj = SpringObject()
    res = run_ramp(obj, ThresholdPredictor(0.0, 6.0, force_scaler()))
    assert res.stop_reason == ACTUATOR_FAULT and res.faulted
    assert "refusing to command 1.5 N" in res.detail
    assert obj.commanded == pytest.approx([0.1, 0.2])
    assert res.max_commanded_N == pytest.approx(0.2)


# ------------------------------------------------------------- stuck force
class _FrozenForce:
    """Commands pass through; the force reading freezes after ``ok`` reads."""

    def __init__(self, inner: SpringObject, ok: int) -> None:
        self.inner, self.ok, self.count = inner, ok, 0
        self.frozen: float | None = None

    def apply_force(self, newtons: float) -> None:
        self.inner.apply_force(newtons)

    def read_force(self) -> float:
        self.count += 1
        if self.count <= self.ok:
            return self.inner.read_force()
        if self.frozen is None:
            self.frozen = self.inner.force
        return self.frozen


@pytest.mark.parametrize(("freeze_after", "n_commands"), [(0, 4), (9, 6)])
def test_a_stuck_force_stops_after_exactly_stuck_steps_flat_steps(freeze_after: int,
                                                                  n_commands: int) -> None:
    """stuck_steps=3: the settled force flat over 3 steps (4 readings) while the command
    rose. Frozen from the start: readings of steps 0..3 are flat, so the ramp stops at step 3
    (4 commands); frozen from the 10th read (inside step 2): steps 2..5 are flat, 6 commands."""
    obj = SpringObject()
    pred = ThresholdPredictor(scaled_force(0.35), scaled_force(5.0), force_scaler())
    res = run_ramp(obj, pred, gripper=_FrozenForce(obj, freeze_after), stuck_steps=3)
    assert res.stop_reason == FORCE_STUCK and res.faulted
    assert len(obj.commanded) == n_commands
    assert "over 3 steps" in res.detail


# ------------------------------------------------------------------- camera
class _Camera:
    """A hand camera whose read takes ``cost_s`` on the clock and whose frame time is
    ``stamp`` (None: the clock's time)."""

    def __init__(self, clock: ManualClock, cost_s: float = 0.0,
                 stamp: float | None = None) -> None:
        self.clock, self.cost_s, self.stamp, self.reads = clock, cost_s, stamp, 0

    def read(self) -> tuple[np.ndarray, float]:
        self.reads += 1
        self.clock.sleep(self.cost_s)
        t = self.clock.now() if self.stamp is None else self.stamp
        return np.full((8, 8, 3), self.reads % 255, np.uint8), t


def test_a_camera_read_slower_than_the_timeout_stops_the_ramp() -> None:
    obj, clock = SpringObject(), ManualClock()
    pred = ThresholdPredictor(0.0, 6.0, force_scaler())
    res = run_ramp(obj, pred, camera=_Camera(clock, cost_s=1.0), clock=clock, read_timeout_s=0.5)
    assert res.stop_reason == SENSOR_TIMEOUT and res.faulted
    assert "camera read took 1.000 s (limit 0.5 s)" in res.detail
    assert obj.commanded == pytest.approx([0.1])


def test_a_stale_camera_frame_is_recorded_once(monkeypatch: pytest.MonkeyPatch,
                                               tmp_path: Path) -> None:
    """A camera that keeps returning the same frame time (a stalled driver) gives one frame,
    not one per read with equal times."""
    written: dict[str, list] = {}

    def fake_write_mp4(path, frames, times):
        written["frames"], written["times"] = list(frames), list(times)
        Path(path).write_bytes(b"mp4")
        return Path(path)

    monkeypatch.setattr(force_adjuster, "write_mp4", fake_write_mp4)
    obj, clock = SpringObject(), ManualClock()
    camera = _Camera(clock, stamp=0.05)
    pred = ThresholdPredictor(0.0, 6.0, force_scaler())
    res = ForceAdjuster(samples_per_step=4, step_duration_s=0.4, camera_fps=15.0).run(
        pred, "sponge", obj, obj, camera=camera, clock=clock, camera_dir=tmp_path)
    assert res.stop_reason == REACHED_MAXIMUM
    assert camera.reads > 10
    assert len(written["frames"]) == 1 and written["times"] == pytest.approx([0.05])


# ------------------------------------------------------------- clock / predictor
class _NaNClock(ManualClock):
    def now(self) -> float:
        return math.nan


def test_a_clock_that_reads_nan_from_the_start_commands_nothing() -> None:
    obj = SpringObject()
    res = ForceAdjuster(samples_per_step=4, step_duration_s=0.4).run(
        ThresholdPredictor(5.0, 6.0, force_scaler()), "sponge", obj, obj, clock=_NaNClock())
    assert res.stop_reason == CLOCK_FAULT and res.faulted and not res.holds_object
    assert "clock read nan at the start" in res.detail
    assert obj.commanded == [] and res.trial is None


class _ClockGoingNaN(ManualClock):
    """Reads NaN from its ``bad_from``-th reading on."""

    def __init__(self, bad_from: int) -> None:
        super().__init__()
        self.reads, self.bad_from = 0, bad_from

    def now(self) -> float:
        self.reads += 1
        return math.nan if self.reads >= self.bad_from else super().now()


def test_a_clock_that_turns_nan_mid_ramp_is_a_clock_fault_with_the_record_kept() -> None:
    """The ramp stops at the step where the clock failed, keeps the samples timed before
    it, and the record is a valid trial (before, NaN sample times made run() raise)."""
    obj = SpringObject()
    clock = _ClockGoingNaN(bad_from=20)
    res = ForceAdjuster(samples_per_step=4, step_duration_s=0.4).run(
        ThresholdPredictor(5.0, 6.0, force_scaler()), "sponge", obj, obj, clock=clock)
    assert res.stop_reason == CLOCK_FAULT and res.faulted and not res.holds_object
    assert "clock read nan during step" in res.detail
    assert 1 <= len(obj.commanded) < 14
    assert res.trial is not None and np.all(np.isfinite(res.trial.time_s))


@pytest.mark.parametrize("bad_state", [3, -1])
def test_a_predicted_state_outside_the_three_is_a_predictor_fault(bad_state: int) -> None:
    obj = SpringObject()

    class OutOfRange(ThresholdPredictor):
        def step(self, u_t: np.ndarray):
            state, scores = super().step(u_t)
            return (bad_state if len(self.inputs) == 3 else state), scores

    res = run_ramp(obj, OutOfRange(scaled_force(0.35), scaled_force(0.95), force_scaler()))
    assert res.stop_reason == PREDICTOR_FAULT and res.faulted
    assert f"state={bad_state}" in res.detail
    assert obj.commanded == pytest.approx([0.1, 0.2, 0.3])


def test_the_step_duration_tolerance_is_a_share_of_each_training_trials_step() -> None:
    # 1.0 s against 0.79 s steps is 0.21 s off: more than 25 % of 0.79 s (0.1975 s)
    held, note = held_step_duration(1.0, [0.79], "box")
    assert held == 1.0 and note is not None and "training steps lasted 0.79 s" in note
    assert held_step_duration(1.0, [0.81], "box") == (1.0, None)   # 0.19 <= 0.2025


# ------------------------------------------------------------ stability report
def _closed_loop(seed: int, *, deform_N: float, gt_grasp_step: int, gt_deform_step: int,
                 success: bool, sensor_ok: int | None = None) -> Trial:
    """A ramp on the fakes with simulator-like ground truth half a step before the given
    steps; ``sensor_ok`` reads succeed, then the sensor is unplugged (a fault)."""
    obj = SpringObject(seed=seed)

    class Unplugged:
        count = 0

        def read(self):
            self.count += 1
            if sensor_ok is not None and self.count > sensor_ok:
                raise ConnectionError("unplugged")
            return obj.read()

    pred = ThresholdPredictor(scaled_force(0.35), scaled_force(deform_N), force_scaler())
    res = ForceAdjuster(samples_per_step=3, step_duration_s=0.3).run(
        pred, "rice_ball", obj, Unplugged(), clock=ManualClock(), trial_id=f"cl-{seed}")
    trial = res.trial
    assert trial is not None
    return with_ground_truth(trial, seed, gt_grasp_step, gt_deform_step, success)


def test_a_faulted_run_is_never_in_the_appropriate_interval() -> None:
    # unplugged at the first read of step 4 (3 reads per step): steps 0..3 were predicted
    # and step 3 (0.4 N) is appropriate by the ground truth, but the run is a fault
    trial = _closed_loop(11, deform_N=5.0, gt_grasp_step=2, gt_deform_step=9, success=False,
                         sensor_ok=12)
    assert trial.extra["control"]["faulted"] is True
    row = stability_report([trial])["trials"][0]
    assert row["gt_states"][len(row["predicted_next"]) - 1] == APPROPRIATE
    assert row["in_appropriate_interval"] is False


def test_held_and_carried_needs_both_the_interval_and_the_carry() -> None:
    # cl-1 holds inside the interval and carries; cl-3 carries but held 0.9 N past the
    # deformation (step 6): a carry alone is no success
    ok = _closed_loop(1, deform_N=0.85, gt_grasp_step=3, gt_deform_step=8, success=True)
    dented = _closed_loop(3, deform_N=0.95, gt_grasp_step=3, gt_deform_step=6, success=True)
    overall = stability_report([ok, dented])["overall"]
    assert (overall["in_appropriate_interval"], overall["transport_success"]) == (1, 2)
    assert overall["held_and_carried"] == 1 and overall["held_and_carried_of"] == 2
    ci = stats.binomtest(1, 2).proportion_ci(confidence_level=0.95, method="wilson")
    assert overall["held_and_carried_ci95"] == pytest.approx([ci.low, ci.high])


def test_the_held_and_carried_interval_is_over_the_runs_with_a_transport_record() -> None:
    real = []
    for seed in (5, 6):  # real-robot runs: a human annotation, no transport record
        trial = _closed_loop(seed, deform_N=0.85, gt_grasp_step=3, gt_deform_step=8,
                             success=True)
        del trial.extra["ground_truth"], trial.extra["transport"]
        times = step_times(trial)
        trial.annotations = [Annotation(float(times[2] - 0.05), float(times[-1] + 1.0),
                                        "human", "me")]
        real.append(trial)
    sim = _closed_loop(7, deform_N=0.85, gt_grasp_step=3, gt_deform_step=8, success=True)
    overall = stability_report([*real, sim])["overall"]
    assert (overall["held_and_carried"], overall["held_and_carried_of"]) == (1, 1)
    ci = stats.binomtest(1, 1).proportion_ci(confidence_level=0.95, method="wilson")
    assert overall["held_and_carried_ci95"] == pytest.approx([ci.low, ci.high])


def test_ground_truth_times_never_reached_leave_the_later_states_out(make_trial) -> None:
    trial = make_trial(n_steps=5, annotate=False)
    times = step_times(trial)
    assert ground_truth_states(trial, None, None).tolist() == [SLIDING] * 5
    assert ground_truth_states(trial, float(times[1]), None).tolist() == \
        [SLIDING] + [APPROPRIATE] * 4
    assert ground_truth_states(trial, float(times[1]), float(times[3])).tolist() == \
        [SLIDING, APPROPRIATE, APPROPRIATE, EXCESSIVE, EXCESSIVE]


def test_no_replay_beyond_the_top_of_the_ladder() -> None:
    ladder = (0.1, 0.2, 0.3)
    assert next_step_truth(get_object("rice_ball"), 0, list(ladder), sim_adjuster(), ladder,
                           1.0) == (None, None)
    assert next_step_truth(get_object("rice_ball"), 0, [], sim_adjuster(), ladder,
                           1.0) == (None, None)


def test_the_grasp_step_of_a_jump_from_sliding_to_excessive_is_the_first_excessive() -> None:
    states = np.array([SLIDING, SLIDING, EXCESSIVE, EXCESSIVE])
    assert _first(states, APPROPRIATE, above=True) == 2
    assert _first(states, EXCESSIVE, above=False) == 2
    assert _first(np.array([SLIDING, APPROPRIATE, EXCESSIVE]), APPROPRIATE, above=True) == 1
    assert _first(np.array([SLIDING, SLIDING]), APPROPRIATE, above=True) is None

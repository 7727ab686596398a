"""ForceAdjuster on hand-made fakes: decisions, recording, limits and injected faults."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from graspstate.control.force_adjuster import (
    ACTUATOR_FAULT,
    EXCESSIVE_BEFORE_APPROPRIATE,
    EXCESSIVE_NEXT,
    FORCE_STUCK,
    PREDICTOR_FAULT,
    REACHED_MAXIMUM,
    SENSOR_FAULT,
    SENSOR_TIMEOUT,
    SLIDING_AT_MAXIMUM,
    ForceAdjuster,
    force_ladder,
)
from graspstate.data.store import Dataset
from graspstate.features import raw_step_features
from graspstate.states import APPROPRIATE, EXCESSIVE, SLIDING

from .fakes import (
    ManualClock,
    SpringObject,
    ThresholdPredictor,
    force_scaler,
    run_ramp,
    scaled_force,
)


def test_stops_when_next_step_is_excessive_and_holds_current_level() -> None:
    obj = SpringObject()
    pred = ThresholdPredictor(scaled_force(0.35), scaled_force(0.85), force_scaler())
    res = run_ramp(obj, pred)
    assert res.stop_reason == EXCESSIVE_NEXT and not res.faulted
    assert res.chosen_force_N == pytest.approx(0.8)
    assert obj.commanded == pytest.approx([0.1 * k for k in range(1, 9)])
    assert res.predicted_states[-1] == EXCESSIVE
    assert res.predicted_states[-2] == APPROPRIATE
    assert pred.used == ["sponge"] and pred.resets == 1


def test_online_u_equals_the_offline_features_of_the_recorded_trial(tmp_path: Path) -> None:
    obj = SpringObject(seed=3)
    scaler = force_scaler()
    pred = ThresholdPredictor(scaled_force(0.35), scaled_force(0.95), scaler)
    res = run_ramp(obj, pred)
    trial = res.trial
    assert trial is not None
    trial.validate()
    offline = scaler.transform(raw_step_features(trial))
    np.testing.assert_allclose(np.stack(pred.inputs), offline, rtol=0, atol=1e-12)
    assert trial.n_steps == len(res.steps) == 9
    record = trial.extra["control"]
    assert record["stop_reason"] == EXCESSIVE_NEXT
    assert record["chosen_force_N"] == pytest.approx(0.9)
    assert [s["commanded_N"] for s in record["steps"]] == pytest.approx(obj.commanded)
    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([trial])
    back = ds.load("sponge", trial.trial_id)
    assert back.extra["control"]["stop_reason"] == EXCESSIVE_NEXT
    np.testing.assert_array_equal(back.force_N, trial.force_N)


def test_sliding_at_the_maximum_is_reported() -> None:
    obj = SpringObject()
    pred = ThresholdPredictor(5.0, 6.0, force_scaler())  # never leaves sliding
    res = run_ramp(obj, pred)
    assert res.stop_reason == SLIDING_AT_MAXIMUM
    assert res.chosen_force_N == pytest.approx(1.4) and max(obj.commanded) <= 1.4
    assert not res.holds_object  # it would slip: not lifted


def test_excessive_predicted_at_the_first_step_is_not_carried() -> None:
    obj = SpringObject()
    pred = ThresholdPredictor(-1.0, -0.5, force_scaler())  # excessive from the start
    res = run_ramp(obj, pred)
    assert res.stop_reason == EXCESSIVE_BEFORE_APPROPRIATE
    assert obj.commanded == [pytest.approx(0.1)] and len(res.steps) == 1
    assert res.chosen_force_N == pytest.approx(0.1) and not res.holds_object


def test_reached_maximum_without_excess() -> None:
    obj = SpringObject()
    pred = ThresholdPredictor(0.0, 6.0, force_scaler())
    res = run_ramp(obj, pred)
    assert res.stop_reason == REACHED_MAXIMUM and res.chosen_force_N == pytest.approx(1.4)


def test_ladder_is_cut_at_a_lower_maximum() -> None:
    obj = SpringObject()
    pred = ThresholdPredictor(0.0, 6.0, force_scaler())
    res = run_ramp(obj, pred, max_force_N=0.65)
    assert max(obj.commanded) <= 0.65 and res.max_commanded_N == pytest.approx(0.6)
    assert res.trial is not None and len(res.trial.force_steps_N) == 6
    assert force_ladder([0.1, 0.2, 0.3], 0.2) == (0.1, 0.2)
    with pytest.raises(ValueError):
        force_ladder([0.5], 0.2)
    with pytest.raises(ValueError):
        force_ladder([0.1], math.nan)


LADDER_02 = tuple(round(0.2 * k, 1) for k in range(1, 15))


@pytest.fixture
def gsp_on_a_02_ladder(make_trial):
    """A real GSP whose "box" readout was trained on ramps of 0.2 N steps."""
    from dataclasses import replace

    from graspstate.predictor.gsp import GraspStatePredictor

    trials = [replace(make_trial("box", f"t{i}", seed=i, grasp_step=3, deform_step=9),
                      force_steps_N=LADDER_02) for i in range(3)]
    return GraspStatePredictor(n_units=60).fit("box", trials)


def test_the_ladder_is_the_one_the_readout_was_trained_on(gsp_on_a_02_ladder) -> None:
    # the adjuster used to ramp 0.1 N steps whatever the training ramps were, so each
    # prediction "for the next step" was for a step 0.2 N ahead
    obj = SpringObject()
    adjuster = ForceAdjuster(samples_per_step=4, step_duration_s=0.4, max_force_N=2.0)
    assert adjuster.ladder_for(gsp_on_a_02_ladder, "box") == LADDER_02[:10]
    res = adjuster.run(gsp_on_a_02_ladder, "box", obj, obj, clock=ManualClock())
    steps = np.round(np.array(obj.commanded) / 0.2, 9)
    assert len(obj.commanded) >= 1 and np.array_equal(steps, np.arange(1, len(steps) + 1))
    assert res.trial is not None and res.trial.force_steps_N == LADDER_02[:10]


def test_a_ladder_other_than_the_trained_one_is_refused_before_any_command(
        gsp_on_a_02_ladder) -> None:
    from graspstate.data.trial import DEFAULT_FORCE_STEPS_N
    from graspstate.errors import InputError

    obj = SpringObject()
    adjuster = ForceAdjuster(force_steps_N=DEFAULT_FORCE_STEPS_N, samples_per_step=4,
                             step_duration_s=0.4)
    with pytest.raises(InputError, match=r"force_steps_N=.*'box'.*trained on the force steps "
                                         r"\[0\.2, 0\.4,.*2\.8\] N.*cannot command \[0\.1, 0\.2"):
        adjuster.run(gsp_on_a_02_ladder, "box", obj, obj, clock=ManualClock())
    assert obj.commanded == []
    # the trained ladder cut lower is its start, so allowed; a maximum below its first step
    # is not
    assert ForceAdjuster(force_steps_N=LADDER_02[:3], max_force_N=2.8).ladder_for(
        gsp_on_a_02_ladder, "box") == LADDER_02[:3]
    with pytest.raises(InputError, match=r"max_force_N=0\.15: no force step at or below"):
        ForceAdjuster(max_force_N=0.15).ladder_for(gsp_on_a_02_ladder, "box")


# ---------------------------------------------------------------- fault injection
class DropoutSensor:
    """Works for ``ok`` reads, then raises like a disconnected sensor."""

    def __init__(self, inner: SpringObject, ok: int, error: Exception) -> None:
        self.inner, self.ok, self.error, self.count = inner, ok, error, 0

    def read(self) -> np.ndarray:
        self.count += 1
        if self.count > self.ok:
            raise self.error
        return self.inner.read()


class NaNSensor(DropoutSensor):
    def read(self) -> np.ndarray:
        out = self.inner.read()
        self.count += 1
        if self.count > self.ok:
            out[1, 5, 2] = np.nan
        return out


class SlowSensor:
    def __init__(self, inner: SpringObject, clock: ManualClock, ok: int) -> None:
        self.inner, self.clock, self.ok, self.count = inner, clock, ok, 0

    def read(self) -> np.ndarray:
        self.count += 1
        if self.count > self.ok:
            self.clock.sleep(2.0)
        return self.inner.read()


class StuckForceGripper:
    """Commands pass through, but the force reading freezes after ``ok`` reads."""

    def __init__(self, inner: SpringObject, ok: int, value: float | None = None) -> None:
        self.inner, self.ok, self.value, self.count = inner, ok, value, 0
        self.frozen: float | None = None

    def apply_force(self, newtons: float) -> None:
        self.inner.apply_force(newtons)

    def read_force(self) -> float:
        self.count += 1
        if self.count <= self.ok:
            return self.inner.read_force()
        if self.value is not None:
            return self.value
        if self.frozen is None:
            self.frozen = self.inner.force
        return self.frozen


def _assert_safe_stop(obj: SpringObject, res, reason: str, max_n: float = 1.4) -> None:
    assert res.stop_reason == reason and res.faulted
    assert max(obj.commanded, default=0.0) <= max_n
    # nothing was commanded after the fault: the last command is still the held level
    assert res.chosen_force_N == pytest.approx(obj.commanded[-1])
    assert all(b > a for a, b in zip(obj.commanded, obj.commanded[1:], strict=False))


def test_fault_dropout_stops_safely() -> None:
    obj = SpringObject()
    pred = ThresholdPredictor(scaled_force(0.35), scaled_force(0.95), force_scaler())
    res = run_ramp(obj, pred, sensor=DropoutSensor(obj, 4 * 3 + 2, ConnectionError("unplugged")))
    _assert_safe_stop(obj, res, SENSOR_FAULT)
    assert obj.commanded[-1] == pytest.approx(0.4) and "unplugged" in res.detail
    assert res.trial is not None and res.trial.extra["control"]["faulted"] is True


def test_fault_nan_reading_stops_safely() -> None:
    obj = SpringObject()
    pred = ThresholdPredictor(scaled_force(0.35), scaled_force(0.95), force_scaler())
    res = run_ramp(obj, pred, sensor=NaNSensor(obj, 9, RuntimeError()))
    _assert_safe_stop(obj, res, SENSOR_FAULT)
    assert res.trial is not None and np.all(np.isfinite(res.trial.tactile))


def test_fault_nan_force_stops_safely() -> None:
    obj = SpringObject()
    pred = ThresholdPredictor(scaled_force(0.35), scaled_force(0.95), force_scaler())
    res = run_ramp(obj, pred, gripper=StuckForceGripper(obj, 6, value=math.nan))
    _assert_safe_stop(obj, res, SENSOR_FAULT)


def test_fault_timeout_stops_safely() -> None:
    obj = SpringObject()
    clock = ManualClock()
    pred = ThresholdPredictor(scaled_force(0.35), scaled_force(0.95), force_scaler())
    adjuster = ForceAdjuster(samples_per_step=4, step_duration_s=0.4, read_timeout_s=0.5)
    res = adjuster.run(pred, "sponge", obj, SlowSensor(obj, clock, 10), clock=clock)
    _assert_safe_stop(obj, res, SENSOR_TIMEOUT)


@pytest.mark.parametrize("freeze_after", [0, 9, 21])
def test_fault_stuck_force_reading_stops_safely(freeze_after: int) -> None:
    obj = SpringObject()
    pred = ThresholdPredictor(scaled_force(0.35), scaled_force(5.0), force_scaler())
    res = run_ramp(obj, pred, gripper=StuckForceGripper(obj, freeze_after))
    _assert_safe_stop(obj, res, FORCE_STUCK)
    assert len(obj.commanded) <= freeze_after // 4 + 1 + 3 + 1


def test_ctrl_c_stops_safely_and_keeps_the_record() -> None:
    obj = SpringObject()
    pred = ThresholdPredictor(scaled_force(0.35), scaled_force(0.95), force_scaler())
    res = run_ramp(obj, pred, sensor=DropoutSensor(obj, 4 * 5 + 1, KeyboardInterrupt()))
    _assert_safe_stop(obj, res, "interrupted")
    assert res.trial is not None and res.trial.n_samples == 21  # the sample before Ctrl-C too


def test_fault_predictor_nan_stops_safely() -> None:
    obj = SpringObject()

    class Broken(ThresholdPredictor):
        def step(self, u_t: np.ndarray):
            state, scores = super().step(u_t)
            if len(self.inputs) > 2:
                scores = scores * np.nan
            return state, scores

    res = run_ramp(obj, Broken(scaled_force(0.35), scaled_force(0.95), force_scaler()))
    _assert_safe_stop(obj, res, PREDICTOR_FAULT)
    assert len(obj.commanded) == 3


def test_a_jump_from_sliding_to_excessive_is_told_apart() -> None:
    """No level between the two thresholds: the prediction goes sliding -> excessive, so no
    force was ever foreseen as appropriate; the ramp holds where it is and says so."""
    obj = SpringObject()
    pred = ThresholdPredictor(scaled_force(0.55), scaled_force(0.55), force_scaler())
    res = run_ramp(obj, pred)
    assert res.stop_reason == EXCESSIVE_BEFORE_APPROPRIATE and not res.faulted
    assert APPROPRIATE not in res.predicted_states
    assert res.predicted_states[-1] == EXCESSIVE
    assert res.chosen_force_N == pytest.approx(max(obj.commanded)) and max(obj.commanded) < 0.55
    assert "never predicted appropriate" in res.detail


def test_top_of_a_lowered_ladder_predicted_sliding_is_not_carried() -> None:
    """Ladder cut at 0.6 N: the prediction made at 0.5 N says 0.6 N slides, the one made at
    0.6 N says the (absent) 0.7 N step would be appropriate. The held 0.6 N was foreseen as
    sliding, so the ramp must not report a carryable hold."""
    obj = SpringObject()
    pred = ThresholdPredictor(scaled_force(0.65), scaled_force(5.0), force_scaler())
    res = run_ramp(obj, pred, max_force_N=0.6)
    assert res.predicted_states[-2] == SLIDING and res.predicted_states[-1] == APPROPRIATE
    assert res.stop_reason == SLIDING_AT_MAXIMUM and not res.holds_object
    assert res.chosen_force_N == pytest.approx(0.6) and max(obj.commanded) <= 0.6


def test_top_of_the_ladder_predicted_appropriate_is_carried() -> None:
    obj = SpringObject()
    pred = ThresholdPredictor(scaled_force(0.55), scaled_force(5.0), force_scaler())
    res = run_ramp(obj, pred, max_force_N=0.6)
    assert res.predicted_states[-2] == APPROPRIATE
    assert res.stop_reason == REACHED_MAXIMUM and res.holds_object


class NaNThenDropoutSensor(DropoutSensor):
    """A failing fingertip: a non-finite reading, then the read raises (same step)."""

    def __init__(self, inner: SpringObject, nan_at: int, ok: int, error: BaseException) -> None:
        super().__init__(inner, ok, error)  # type: ignore[arg-type]
        self.nan_at = nan_at

    def read(self) -> np.ndarray:
        out = super().read()
        if self.count >= self.nan_at:
            out[0, 3, 2] = np.nan
        return out


@pytest.mark.parametrize("error, reason", [(ConnectionError("unplugged"), SENSOR_FAULT),
                                           (KeyboardInterrupt(), "interrupted")])
def test_non_finite_sample_before_a_mid_step_fault_is_not_recorded(error: BaseException,
                                                                   reason: str) -> None:
    """Sample 10 (step 2, its second) is NaN and sample 11 raises: the run still ends in a
    safe stop with a valid record of the samples before the NaN (it used to raise
    InputError from Trial.validate and lose the run)."""
    obj = SpringObject()
    pred = ThresholdPredictor(scaled_force(0.35), scaled_force(0.95), force_scaler())
    res = run_ramp(obj, pred, sensor=NaNThenDropoutSensor(obj, 10, 10, error))
    _assert_safe_stop(obj, res, reason)
    assert obj.commanded[-1] == pytest.approx(0.3)
    assert res.trial is not None and res.trial.n_samples == 9
    assert np.all(np.isfinite(res.trial.tactile))


def test_non_finite_force_before_a_timeout_is_not_recorded() -> None:
    obj = SpringObject()
    clock = ManualClock()

    class Gripper(StuckForceGripper):
        def read_force(self) -> float:
            self.count += 1
            if self.count == 7:
                return math.nan
            if self.count == 8:
                clock.sleep(2.0)
            return self.inner.read_force()

    pred = ThresholdPredictor(scaled_force(0.35), scaled_force(0.95), force_scaler())
    adjuster = ForceAdjuster(samples_per_step=4, step_duration_s=0.4, read_timeout_s=0.5)
    res = adjuster.run(pred, "sponge", Gripper(obj, 0), obj, clock=clock)
    _assert_safe_stop(obj, res, SENSOR_TIMEOUT)
    assert res.trial is not None and res.trial.n_samples == 6
    assert np.all(np.isfinite(res.trial.force_N))


class FailsAfterSending:
    """The SDK sends the goal, then raises (an action timeout with sync=True, say)."""

    def __init__(self, inner: SpringObject, fail_at: int) -> None:
        self.inner, self.fail_at, self.calls = inner, fail_at, 0

    def apply_force(self, newtons: float) -> None:
        self.calls += 1
        self.inner.apply_force(newtons)
        if self.calls == self.fail_at:
            raise TimeoutError("Timed out waiting for the gripper action")

    def read_force(self) -> float:
        return self.inner.read_force()


def test_a_command_that_raised_after_sending_counts_in_max_commanded() -> None:
    obj = SpringObject()
    pred = ThresholdPredictor(0.0, 6.0, force_scaler())
    res = run_ramp(obj, pred, gripper=FailsAfterSending(obj, fail_at=4))
    assert res.stop_reason == ACTUATOR_FAULT and "Timed out" in res.detail
    assert obj.commanded[-1] == pytest.approx(0.4)            # the gripper got it
    assert res.max_commanded_N == pytest.approx(0.4)          # was 0.3: understated
    assert res.chosen_force_N == pytest.approx(0.3) and res.commands_N[-1] == pytest.approx(0.3)


class CostlySensor:
    """Each read takes ``cost_s`` on the clock (a real sensor or camera is not instant);
    read ``slow_at`` takes ``slow_s`` instead."""

    def __init__(self, inner: SpringObject, clock: ManualClock, cost_s: float,
                 slow_at: int = 0, slow_s: float = 0.0) -> None:
        self.inner, self.clock, self.cost_s = inner, clock, cost_s
        self.slow_at, self.slow_s, self.count = slow_at, slow_s, 0

    def read(self) -> np.ndarray:
        self.count += 1
        self.clock.sleep(self.slow_s if self.count == self.slow_at else self.cost_s)
        return self.inner.read()


@pytest.mark.parametrize("cost_s, slow_at, slow_s, step1_s", [(0.05, 0, 0.0, 0.45),
                                                           (0.0, 6, 0.25, 0.45)])
def test_reads_do_not_stretch_the_step(cost_s: float, slow_at: int, slow_s: float,
                                       step1_s: float) -> None:
    """4 samples over a 0.4 s step: the time spent reading comes out of the next wait, so
    with 50 ms reads the samples keep the 0.1 s grid and a step lasts 0.4 s plus its last
    read (it lasted 0.4 s plus every read, 0.6 s); a single 0.25 s read (the 2nd of step 1)
    delays step 1 by only what it overran the grid, 0.05 s (it used to add the 0.25 s)."""
    obj = SpringObject()
    clock = ManualClock()
    pred = ThresholdPredictor(0.0, 6.0, force_scaler())
    adjuster = ForceAdjuster(samples_per_step=4, step_duration_s=0.4, read_timeout_s=0.5)
    res = adjuster.run(pred, "sponge", obj, CostlySensor(obj, clock, cost_s, slow_at, slow_s),
                       clock=clock)
    assert res.stop_reason == REACHED_MAXIMUM and res.trial is not None
    expected = np.full(len(res.steps) - 1, 0.4 + cost_s)
    expected[0] = step1_s
    np.testing.assert_allclose(np.diff([s.t_s for s in res.steps]), expected, atol=1e-9)
    if cost_s:  # every sample on the step's 0.1 s grid
        trial = res.trial
        for k in range(trial.n_steps):
            np.testing.assert_allclose(np.diff(trial.time_s[trial.step == k]), 0.1, atol=1e-9)


@pytest.mark.parametrize("kw", [{"step_duration_s": math.nan}, {"step_duration_s": math.inf},
                                {"read_timeout_s": math.nan}, {"read_timeout_s": 0.0}])
def test_non_finite_timing_is_refused_before_anything_is_commanded(kw: dict) -> None:
    """A NaN step duration used to pass the ``<= 0`` check and sleep nothing: the ramp ran
    0.1 -> 1.4 N with no settling at all. A NaN read timeout never timed out."""
    obj = SpringObject()
    pred = ThresholdPredictor(0.0, 6.0, force_scaler())
    adjuster = ForceAdjuster(**{"samples_per_step": 4, "step_duration_s": 0.4, **kw})
    with pytest.raises(ValueError):
        adjuster.run(pred, "sponge", obj, obj, clock=ManualClock())
    assert obj.commanded == []



def test_a_robot_part_missing_a_method_is_refused_before_any_command() -> None:
    # a gripper without read_force had been sent 0.1 N before the run ended in sensor_fault
    class NoReadForce:
        def __init__(self) -> None:
            self.commanded: list[float] = []

        def apply_force(self, newtons: float) -> None:
            self.commanded.append(newtons)

    obj, gripper = SpringObject(), NoReadForce()
    pred = ThresholdPredictor(scaled_force(0.35), scaled_force(0.85), force_scaler())
    with pytest.raises(TypeError, match=r"gripper NoReadForce is not a graspstate\.robot\."
                                        r"Gripper: it has no read_force"):
        run_ramp(obj, pred, gripper=gripper)
    assert gripper.commanded == []
    with pytest.raises(TypeError, match=r"tactile object is not a .*TactileSensor.*read"):
        run_ramp(obj, pred, sensor=object())
    with pytest.raises(ValueError, match="camera_fps must be finite and > 0, got 0"):
        ForceAdjuster(camera_fps=0).run(pred, "sponge", obj, obj, camera=obj,
                                        clock=ManualClock())
    assert obj.commanded == []


def test_a_clock_whose_sleep_passes_no_time_is_a_fault() -> None:
    # the ramp ran to the maximum in no time and was reported as a normal stop
    from graspstate.control.force_adjuster import CLOCK_FAULT

    class FrozenClock(ManualClock):
        def sleep(self, seconds: float) -> None:
            return None

    obj = SpringObject()
    pred = ThresholdPredictor(5.0, 6.0, force_scaler())  # would ramp to the top
    res = ForceAdjuster(samples_per_step=4, step_duration_s=0.4).run(
        pred, "sponge", obj, obj, clock=FrozenClock())
    assert res.stop_reason == CLOCK_FAULT and res.faulted and not res.holds_object
    assert obj.commanded == pytest.approx([0.1, 0.2])  # checked from the second step on
    assert "the robot's clock advanced 0.0 s over 2 steps of 0.4 s" in res.detail

    class CoarseClock(ManualClock):  # now() ticks every 50 ms, a step lasts 40 ms
        def now(self) -> float:
            return math.floor(super().now() / 0.05 + 1e-9) * 0.05

    coarse = ForceAdjuster(samples_per_step=4, step_duration_s=0.04).run(
        pred, "sponge", SpringObject(), SpringObject(), clock=CoarseClock())
    assert coarse.stop_reason != CLOCK_FAULT, coarse.detail


def test_steps_last_as_long_as_the_training_trials_by_default(make_trial) -> None:
    # a library user got 1 s steps whatever the training ramps held (the CLI alone adapted)
    from graspstate.predictor.gsp import GraspStatePredictor

    trials = [make_trial("box", f"t{i}", seed=i, dt=0.4) for i in range(2)]  # 2 s steps
    gsp = GraspStatePredictor(n_units=60).fit("box", trials)
    obj = SpringObject()
    res = ForceAdjuster(samples_per_step=4).run(gsp, "box", obj, obj, clock=ManualClock())
    assert res.step_duration_s == 2.0 and res.step_duration_note is None
    ends = res.trial.time_s[np.r_[np.flatnonzero(np.diff(res.trial.step)), -1]]
    np.testing.assert_allclose(np.diff(ends), 2.0)
    given = ForceAdjuster(samples_per_step=4, step_duration_s=0.5).run(
        gsp, "box", obj, obj, clock=ManualClock())
    assert given.step_duration_s == 0.5
    assert "each step is held 0.5 s, but box's training steps lasted 2 s" in \
        given.step_duration_note


def test_held_step_duration_notes_training_trials_far_from_the_median() -> None:
    from graspstate.control.force_adjuster import held_step_duration

    assert held_step_duration(None, [], "box") == (1.0, None)
    assert held_step_duration(None, [1.0, 1.1, 0.95], "box") == (1.0, None)
    held, note = held_step_duration(None, [1.21, 0.40], "box")
    assert held == 0.805 and "training steps lasted 0.4-1.21 s (median 0.805 s)" in note
    # short steps: to 3 significant figures (rounding to 0.01 s made these 0.0 s)
    assert held_step_duration(None, [0.004, 0.004], "box") == (0.004, None)
    assert held_step_duration(None, [0.0149] * 3, "box") == (0.0149, None)

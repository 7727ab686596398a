"""The force adjuster: raise the grip force step by step until the GSP foresees damage.

Paper §IV-C-3: start at the lowest force step (0.1 N) and raise it by one step (0.1 N) at a
time. At step k the gripper holds ``F_k``; the sensors are sampled while the force settles
and the step's settled reading (its last sample) gives the sensor vector

    u_k = scale([mean_16(max(z_left - b_left, 0)), mean_16(max(z_right - b_right, 0)), f_k])

with ``b`` the per-taxel rest reading (median of the first samples of step 0, as in
:mod:`graspstate.features`) and ``scale`` the object's stored min-max scaling. The GSP's
``step(u_k)`` predicts the state at the *next* step ``k + 1``. When that prediction is
excessive the adjuster stops and holds ``F_k`` -- the current level, the last one predicted
appropriate. If ``F_k`` itself was never predicted appropriate (the prediction made at step
``k - 1`` was sliding, or ``k = 0``), the predictor has jumped from sliding to excessive: no
level was foreseen as a good grasp, so the ramp stops there too but says so
(``excessive_before_appropriate``) and the stability runner does not lift the object. When
the top of the ladder is reached it stops there and says whether sliding was still
predicted, for the step beyond it or for the held level itself (the prediction made at
``k - 1``); either way the stability runner does not lift the object.

Safety:

- no command above ``max_force_N`` (default 1.4 N) is ever sent: the ladder is cut at the
  maximum and every command is checked before it leaves;
- a sensor read that raises, returns a wrong shape or a non-finite value, or takes longer
  than ``read_timeout_s`` on the robot's clock, a force reading that stays stuck while the
  command rises, a predictor output that is not finite, a clock that reads NaN or does not
  advance, and Ctrl-C all stop the ramp at once: the
  force is not raised again, the gripper keeps the last commanded level (never more) and
  the result is marked as a fault, so nothing downstream transports the object.

Every sample is recorded; :attr:`ControlResult.trial` is the closed loop as a
:class:`graspstate.data.Trial` (``extra["control"]`` holds the controller's own record:
commanded force, u_k, prediction and scores per step, stop reason), so a run is itself data.
A Ctrl-C while that trial is built (the camera video is encoded then) is held until it is
complete and then raised as :class:`~graspstate.control.interrupts.RecordedInterrupt`, which
carries the finished result.
"""

from __future__ import annotations

import itertools
import math
import tempfile
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from graspstate.control.faults import ActuatorFault, SensorFault, SensorTimeout
from graspstate.control.interrupts import RecordedInterrupt, sigint_held
from graspstate.data.camera import write_mp4
from graspstate.data.trial import DEFAULT_FORCE_STEPS_N, Trial
from graspstate.errors import InputError
from graspstate.features import BASELINE_SAMPLES, FeatureScaler
from graspstate.ladder import is_ladder_prefix, ladder_text
from graspstate.robot import TACTILE_SHAPE, Camera, Clock, Gripper, TactileSensor, WallClock
from graspstate.states import APPROPRIATE, EXCESSIVE, SLIDING, STATE_NAMES

CONTROL_FORMAT_VERSION = 1
_F64 = np.dtype(np.float64)

# stop reasons
EXCESSIVE_NEXT = "excessive_next"
EXCESSIVE_BEFORE_APPROPRIATE = "excessive_before_appropriate"
REACHED_MAXIMUM = "reached_maximum"
SLIDING_AT_MAXIMUM = "sliding_at_maximum"
SENSOR_FAULT = "sensor_fault"
SENSOR_TIMEOUT = "sensor_timeout"
FORCE_STUCK = "force_stuck"
PREDICTOR_FAULT = "predictor_fault"
ACTUATOR_FAULT = "actuator_fault"
INTERRUPTED = "interrupted"
CLOCK_FAULT = "clock_fault"
FAULT_REASONS = (SENSOR_FAULT, SENSOR_TIMEOUT, FORCE_STUCK, PREDICTOR_FAULT, ACTUATOR_FAULT,
                 INTERRUPTED, CLOCK_FAULT)
#: the clock advancing less than this share of ``step_duration_s`` per completed step, over
#: the ramp so far, is a clock fault
MIN_HELD_SHARE = 0.5


class StatePredictor(Protocol):
    """What the adjuster needs from :class:`graspstate.predictor.GraspStatePredictor`."""

    def use(self, object_name: str) -> Any: ...

    def reset(self) -> Any: ...

    def step(self, u_t: np.ndarray) -> tuple[int, np.ndarray]: ...

    def scaler(self, object_name: str) -> FeatureScaler: ...


@dataclass(frozen=True)
class StepRecord:
    """One force step of the closed loop."""

    step: int
    commanded_N: float
    measured_N: float
    t_s: float
    u: np.ndarray
    predicted_next: int
    scores: np.ndarray


@dataclass
class ControlResult:
    """What a closed-loop run did and why it stopped."""

    object: str
    chosen_force_N: float | None
    max_commanded_N: float
    stop_reason: str
    detail: str
    steps: list[StepRecord]
    trial: Trial | None
    commands_N: list[float] = field(default_factory=list)
    clock_start_s: float = 0.0      # robot-clock time of the trial's t = 0
    step_duration_s: float | None = None   # how long each step was held (s)
    step_duration_note: str | None = None  # held far off the training trials' steps

    @property
    def faulted(self) -> bool:
        return self.stop_reason in FAULT_REASONS

    @property
    def holds_object(self) -> bool:
        """The ramp ended on a level meant to carry the object: no fault, not a jump from
        sliding to excessive (no level was ever predicted appropriate), and not sliding still
        predicted at the maximum (the object would slip)."""
        return (not self.faulted and self.chosen_force_N is not None
                and self.stop_reason not in (EXCESSIVE_BEFORE_APPROPRIATE, SLIDING_AT_MAXIMUM))

    @property
    def predicted_states(self) -> np.ndarray:
        """Prediction made at step k for step k + 1, k = 0..n-1."""
        return np.asarray([s.predicted_next for s in self.steps], dtype=np.int64)

    def control_record(self) -> dict[str, Any]:
        """The JSON kept in ``trial.extra["control"]``."""
        return control_record(self)


def force_ladder(force_steps_N: Sequence[float], max_force_N: float) -> tuple[float, ...]:
    """The force steps at or below the maximum (a ladder never goes past it)."""
    if not (math.isfinite(max_force_N) and max_force_N > 0):
        raise ValueError(f"max_force_N must be positive and finite, got {max_force_N!r}")
    ladder = tuple(float(f) for f in force_steps_N if float(f) <= max_force_N + 1e-9)
    if not ladder:
        raise ValueError(f"no force step at or below the maximum {max_force_N} N")
    if any(b <= a for a, b in itertools.pairwise(ladder)) or ladder[0] <= 0:
        raise ValueError("force steps must be positive and strictly increasing")
    return ladder


def settled_features(tactile_last: np.ndarray, baseline: np.ndarray, force_N: float,
                     out: np.ndarray | None = None) -> np.ndarray:
    """Raw (unscaled) u of one step: cleaned left/right z displacement and the force."""
    out = np.empty(3) if out is None else out
    dz = tactile_last[:, :, 2] - baseline[:, :, 2]
    np.maximum(dz, 0.0, out=dz)
    out[0] = dz[0].sum() / dz.shape[1]
    out[1] = dz[1].sum() / dz.shape[1]
    out[2] = force_N
    return out


class _FastScaler:
    """:meth:`FeatureScaler.transform` for one row, with the constants computed once."""

    def __init__(self, scaler: FeatureScaler) -> None:
        if scaler.low_ is None or scaler.high_ is None:
            raise RuntimeError("the object's FeatureScaler is not fitted")
        span = np.asarray(scaler.high_, dtype=np.float64) - scaler.low_
        self.low = np.asarray(scaler.low_, dtype=np.float64)
        self.inv = np.where(span > 0, 1.0 / np.where(span > 0, span, 1.0), 0.0)
        self.live = span > 0

    def __call__(self, raw: np.ndarray) -> np.ndarray:
        u = (raw - self.low) * self.inv
        np.clip(u, 0.0, 1.0, out=u)
        u[~self.live] = 0.0
        return u


#: seconds a force step is held when neither given nor known from the training trials
DEFAULT_STEP_DURATION_S = 1.0
#: a held step more than this share off a training trial's step duration gets a note
STEP_DURATION_TOLERANCE = 0.25


def held_step_duration(given: float | None, trained: Sequence[float], obj: str
                       ) -> tuple[float, str | None]:
    """The seconds each force step is held, and a note when that is more than
    :data:`STEP_DURATION_TOLERANCE` off the step duration of any training trial
    (``trained``, one per trial): ``given`` if not None, else the training trials' median (to
    3 significant figures), else :data:`DEFAULT_STEP_DURATION_S`. A step's settled reading
    depends on how long it is held (creep), so the readout is fed readings like its training
    ones only when its steps last about as long."""
    if given is None:  # to 3 significant figures (rounding to 0.01 s made 0.004 s steps 0)
        held = float(f"{np.median(trained):.3g}") if trained else DEFAULT_STEP_DURATION_S
    else:
        held = float(given)
    if not [d for d in trained if abs(held - d) > STEP_DURATION_TOLERANCE * d]:
        return held, None
    lo, hi = f"{min(trained):.3g}", f"{max(trained):.3g}"
    lasted = (f"lasted {lo} s" if lo == hi else
              f"lasted {lo}-{hi} s (median {float(np.median(trained)):.3g} s)")
    return held, (f"each step is held {held:g} s, but {obj}'s training steps {lasted}: a "
                  "step's settled reading depends on how long it is held (creep), so the "
                  "readout sees readings unlike those of the training trials more than "
                  f"{STEP_DURATION_TOLERANCE:.0%} off")


def check_robot_parts(predictor: Any, gripper: Any, tactile: Any, camera: Any,
                      clock: Any) -> None:
    """A TypeError naming the part and the methods it lacks, before anything is commanded
    (a gripper without ``read_force`` had been sent its first force before the run failed)."""
    parts = [("gripper", gripper, Gripper, ("apply_force", "read_force")),
             ("tactile", tactile, TactileSensor, ("read",)),
             ("predictor", predictor, None, ("use", "reset", "step", "scaler"))]
    if camera is not None:
        parts.append(("camera", camera, Camera, ("read",)))
    if clock is not None:
        parts.append(("clock", clock, Clock, ("now", "sleep")))
    for what, part, protocol, methods in parts:
        missing = [m for m in methods if not callable(getattr(part, m, None))]
        if missing:
            kind = (f"graspstate.robot.{protocol.__name__}" if protocol is not None
                    else "StatePredictor")
            raise TypeError(f"{what} {type(part).__name__} is not a {kind}: it has no "
                            f"{', '.join(missing)}")


class ForceAdjuster:
    """Closed-loop grip-force ramp driven by the grasp state predictor (see module doc).

    Hyperparameters: ``force_steps_N`` (the ladder; None, the default: the one the object's
    readout was trained on, :meth:`ladder_for`, else 0.1..1.4 N), ``max_force_N``
    (hard ceiling), ``step_duration_s`` (None, the default: as long as the object's training
    trials held theirs, :meth:`step_duration_for`, else 1 s) and ``samples_per_step``
    (sampling within a step on the robot's clock), ``read_timeout_s`` (a sensor read slower
    than this is a fault),
    ``stuck_steps`` / ``stuck_tolerance_N`` (the measured force changing by less than the
    tolerance over that many steps while the command rose is a stuck reading),
    ``record_camera`` / ``camera_fps`` (read the camera at about that rate and write the frames
    to the trial's MP4).
    """

    def __init__(self, *, force_steps_N: Sequence[float] | None = None,
                 max_force_N: float = 1.4, step_duration_s: float | None = None,
                 samples_per_step: int = 10, read_timeout_s: float = 0.5,
                 stuck_steps: int = 3, stuck_tolerance_N: float = 0.01,
                 record_camera: bool = True, camera_fps: float = 15.0) -> None:
        self.force_steps_N = (None if force_steps_N is None
                              else tuple(float(f) for f in force_steps_N))
        self.max_force_N = float(max_force_N)
        self.step_duration_s = None if step_duration_s is None else float(step_duration_s)
        self.samples_per_step = int(samples_per_step)
        self.read_timeout_s = float(read_timeout_s)
        self.stuck_steps = int(stuck_steps)
        self.stuck_tolerance_N = float(stuck_tolerance_N)
        self.record_camera = bool(record_camera)
        self.camera_fps = float(camera_fps)

    def ladder_for(self, predictor: Any, object_name: str) -> tuple[float, ...]:
        """The force steps a run on ``object_name`` commands: ``force_steps_N`` (None: the
        ladder the object's readout was trained on, ``predictor.training_ladder(object)``
        when the predictor says, else 0.1..1.4 N), cut at ``max_force_N``.

        Each prediction is for the next step of the ladder the readout was trained on, so a
        ladder that is not the start of that one (another step size, another start) is an
        :class:`InputError` naming both, as is a maximum below the first step.
        """
        trained_of = getattr(predictor, "training_ladder", None)
        trained = trained_of(object_name) if trained_of is not None else None
        steps = self.force_steps_N if self.force_steps_N is not None else (
            trained if trained is not None else DEFAULT_FORCE_STEPS_N)
        try:
            ladder = force_ladder(steps, self.max_force_N)
        except ValueError as exc:
            raise InputError(str(exc), field="max_force_N", value=self.max_force_N) from None
        if trained is not None and not is_ladder_prefix(ladder, trained):
            raise InputError(
                f"object {object_name!r}'s readout was trained on the force steps "
                f"{ladder_text(trained)}; each prediction is for the next of those, so this "
                f"run cannot command {ladder_text(ladder)} (leave force_steps_N unset to use "
                "the trained ones)", field="force_steps_N", value=list(ladder))
        return ladder

    def step_duration_for(self, predictor: Any, object_name: str) -> tuple[float, str | None]:
        """How long a run on ``object_name`` holds each force step, and a note when that is
        far off the training trials' (:func:`held_step_duration`): ``step_duration_s``, or,
        when None, the median of ``predictor.training_step_durations(object)`` when the
        predictor says, else 1 s."""
        durations_of = getattr(predictor, "training_step_durations", None)
        trained = list(durations_of(object_name)) if durations_of is not None else []
        return held_step_duration(self.step_duration_s, trained, object_name)

    # ------------------------------------------------------------------ run
    def run(self, predictor: StatePredictor, object_name: str, gripper: Gripper,
            tactile: TactileSensor, *, camera: Camera | None = None, clock: Clock | None = None,
            trial_id: str = "control_01", camera_dir: str | Path | None = None,
            extra: dict[str, Any] | None = None) -> ControlResult:
        """Run one ramp on the object now between the fingers; see the module doc.

        The predictor is switched to ``object_name`` and reset (``use``, ``reset``): after
        the run it is still that object's, holding the ramp's last reservoir state.
        """
        step_s, step_note = self.step_duration_for(predictor, object_name)
        if self.samples_per_step < 1 or not (math.isfinite(step_s) and step_s > 0):
            raise ValueError("samples_per_step must be >= 1 and step_duration_s finite and > 0"
                             f", got {self.samples_per_step!r}, {step_s!r}")
        if not self.read_timeout_s > 0:  # NaN never timed out; inf turns the check off
            raise ValueError(f"read_timeout_s must be > 0, got {self.read_timeout_s!r}")
        if self.record_camera and camera is not None and not (
                math.isfinite(self.camera_fps) and self.camera_fps > 0):
            raise ValueError(f"camera_fps must be finite and > 0, got {self.camera_fps!r}")
        check_robot_parts(predictor, gripper, tactile, camera, clock)
        ladder = self.ladder_for(predictor, object_name)
        clock = clock if clock is not None else WallClock()
        predictor.use(object_name)
        predictor.reset()
        scaler = predictor.scaler(object_name)
        run = _Run(self, ladder, step_s, gripper, tactile, camera, clock)
        try:
            reason, detail = run.ramp(predictor, scaler)
        except KeyboardInterrupt:  # Ctrl-C on the robot: stop raising, keep the record
            reason, detail = INTERRUPTED, "interrupted by the user; holding the last command"
        chosen = run.commands[-1] if run.commands else None
        result = ControlResult(object=object_name, chosen_force_N=chosen,
                               max_commanded_N=max(run.attempted_max,
                                                   max(run.commands, default=0.0)),
                               stop_reason=reason, detail=detail, steps=run.steps,
                               trial=None, commands_N=list(run.commands),
                               clock_start_s=float(run.t0), step_duration_s=step_s,
                               step_duration_note=step_note)
        # a second Ctrl-C while the record is built (the camera video is encoded here) must
        # not lose the run: held until it is complete, then raised with the result
        with sigint_held() as held:
            result.trial = run.to_trial(object_name, trial_id, ladder, result, camera_dir,
                                        extra)
        if held:
            raise RecordedInterrupt(result)
        return result


class _ClockReadingFault(Exception):
    """The robot's clock gave a reading that is not a finite number (NaN, inf)."""


class _Run:
    """State of one ramp: preallocated sample buffers and the per-step records."""

    def __init__(self, cfg: ForceAdjuster, ladder: tuple[float, ...], step_s: float,
                 gripper: Gripper, tactile: TactileSensor, camera: Camera | None,
                 clock: Clock) -> None:
        self.cfg = cfg
        self.ladder = ladder
        self.step_s = step_s
        self.gripper = gripper
        self.tactile = tactile
        self.camera = camera if cfg.record_camera else None
        self.clock = clock
        n = len(ladder) * cfg.samples_per_step
        self.time_s = np.empty(n)
        self.force_N = np.empty(n)
        self.step = np.empty(n, dtype=np.int64)
        self.tac = np.empty((n, *TACTILE_SHAPE))
        self.n = 0
        self.frames: list[np.ndarray] = []
        self.frame_times: list[float] = []
        self.steps: list[StepRecord] = []
        self.commands: list[float] = []
        self.attempted_max = 0.0
        self.baseline: np.ndarray | None = None
        self.settled_force: list[float] = []
        self.next_frame_t = 0.0
        self.t0 = clock.now()

    # ------------------------------------------------------------ actuation
    def command(self, force: float) -> None:
        if not (math.isfinite(force) and 0 <= force <= self.cfg.max_force_N + 1e-9):
            raise ActuatorFault(f"refusing to command {force!r} N (maximum "
                                f"{self.cfg.max_force_N:g} N)")
        # sent before the SDK answers: a command that then raises may still have reached the
        # gripper, so max_commanded_N counts it (commands/chosen keep acknowledged ones only)
        before, self.attempted_max = self.attempted_max, max(self.attempted_max, force)
        try:
            self.gripper.apply_force(force)
        except ActuatorFault as exc:
            if not exc.sent:  # the adapter refused it before sending: it never left
                self.attempted_max = before
            raise
        self.commands.append(force)

    # -------------------------------------------------------------- sensing
    def _timed(self, what: str, read: Callable[[], Any]) -> Any:
        start = self.clock.now()
        value = read()
        took = self.clock.now() - start
        if took > self.cfg.read_timeout_s:
            raise SensorTimeout(f"{what} read took {took:.3f} s "
                                f"(limit {self.cfg.read_timeout_s:g} s)")
        return value

    def sample_step(self, k: int, dt: float) -> None:
        """Sample step ``k``: ``samples_per_step`` times wait and read the sensors, ``dt``
        apart: the time the reads (and camera frames) take is taken off the next wait, and a
        read that overran the grid is made up by the following ones, so the step lasts
        ``step_duration_s`` plus its last read, not plus every read.

        The hot loop of the controller: locals only; samples are kept in lists and written
        to the buffers once per step (also when a read fails, so the record keeps them).
        """
        now, sleep = self.clock.now, self.clock.sleep
        isfinite = math.isfinite
        read, read_force = self.tactile.read, self.gripper.read_force
        timeout, t0, tac_buf = self.cfg.read_timeout_s, self.t0, self.tac
        camera = self.camera
        times: list[float] = []
        forces: list[float] = []
        i = self.n
        behind = 0.0  # time the loop spent since the last wait ended, still to be made up
        try:
            for _ in range(self.cfg.samples_per_step):
                wait = dt - behind  # reads (and frames) count toward the dt between samples
                if wait > 0:
                    sleep(wait)
                start = now()
                tac = read()
                if type(tac) is not np.ndarray or tac.dtype is not _F64:
                    tac = np.asarray(tac, dtype=np.float64)
                if tac.shape != TACTILE_SHAPE:
                    raise SensorFault(f"tactile reading has shape {tac.shape}, expected "
                                      f"{TACTILE_SHAPE}")
                force = read_force()
                end = now()
                if not isfinite(end):
                    raise _ClockReadingFault(f"the robot's clock read {end!r} during step {k}")
                if end - start > timeout:
                    raise SensorTimeout(f"sensor reads took {end - start:.3f} s "
                                        f"(limit {timeout:g} s)")
                tac_buf[i + len(times)] = tac
                times.append(end - t0)
                forces.append(force)
                if camera is not None and end - t0 >= self.next_frame_t:
                    self.grab_frame(end - t0)
                    end = now()
                behind = max(0.0, -wait) + (end - start)
        finally:
            self.flush(k, times, forces)

    def flush(self, k: int, times: list[float], forces: list[float]) -> None:
        m = len(times)
        if m == 0:
            return
        i = self.n
        t = np.asarray(times, dtype=np.float64)
        prev = self.time_s[i - 1] if i else -np.inf
        if t[0] <= prev or (m > 1 and np.any(np.diff(t) <= 0)):
            for j in range(m):  # a clock that did not advance: keep time strictly increasing
                prev = t[j] = max(t[j], float(np.nextafter(prev, np.inf)))
        self.time_s[i: i + m] = t
        try:
            self.force_N[i: i + m] = np.asarray(forces, dtype=np.float64)
        except (TypeError, ValueError) as exc:
            raise SensorFault(f"force reading is not a number: {exc}") from exc
        self.step[i: i + m] = k
        self.n = i + m

    def grab_frame(self, t: float) -> None:
        self.next_frame_t = t + 1.0 / self.cfg.camera_fps
        assert self.camera is not None
        frame, ft = self._timed("camera", self.camera.read)
        ft = float(ft) - self.t0
        if not self.frame_times or ft >= self.frame_times[-1] + 1e-3:
            self.frames.append(np.asarray(frame, dtype=np.uint8))
            self.frame_times.append(max(ft, 0.0))

    def check_step(self, first: int) -> None:
        """Samples ``first..n-1`` are finite; else keep only those before the first bad one."""
        what = self.trim_non_finite(first)
        if what is not None:
            raise SensorFault(what)

    def trim_non_finite(self, first: int) -> str | None:
        """Drop samples ``first..n-1`` from the first non-finite one on; say what it was."""
        tac = self.tac[first: self.n]
        force = self.force_N[first: self.n]
        if np.isfinite(tac).all() and np.isfinite(force).all():
            return None
        bad_tac = ~np.isfinite(tac).reshape(tac.shape[0], -1).all(axis=1)
        bad = np.flatnonzero(bad_tac | ~np.isfinite(force))[0]
        what = "tactile reading holds a non-finite value" if bad_tac[bad] else \
            f"force reading is not finite: {float(force[bad])!r}"
        self.n = first + int(bad)
        return f"{what} (step {int(self.step[first])}, sample {int(bad)})"

    # --------------------------------------------------------------- the ramp
    def ramp(self, predictor: StatePredictor, scaler: FeatureScaler) -> tuple[str, str]:
        cfg = self.cfg
        dt = self.step_s / cfg.samples_per_step
        raw = np.empty(3)
        scale = _FastScaler(scaler)
        if not math.isfinite(self.t0):  # nothing to time the samples by: command nothing
            return CLOCK_FAULT, f"the robot's clock read {self.t0!r} at the start of the ramp"
        for k, force in enumerate(self.ladder):
            try:
                self.command(force)
            except ActuatorFault as exc:
                return ACTUATOR_FAULT, str(exc)
            except Exception as exc:  # the robot SDK failed: stop where we are
                return ACTUATOR_FAULT, f"{type(exc).__name__}: {exc}"
            first = self.n
            try:
                try:
                    self.sample_step(k, dt)
                except BaseException:  # a read failed mid-step: record only finite samples
                    self.trim_non_finite(first)
                    raise
                self.check_step(first)
            except _ClockReadingFault as exc:
                return CLOCK_FAULT, str(exc)
            except SensorTimeout as exc:
                return SENSOR_TIMEOUT, str(exc)
            except SensorFault as exc:
                return SENSOR_FAULT, str(exc)
            except Exception as exc:  # any other failure of a sensor read
                return SENSOR_FAULT, f"{type(exc).__name__}: {exc}"
            # from the run's start, over the steps before this one (a clock that ticks more
            # coarsely than a step reads 0 s over the first step, not over the later ones)
            elapsed = self.clock.now() - self.t0
            if not elapsed >= MIN_HELD_SHARE * k * self.step_s:  # NaN too
                return CLOCK_FAULT, (f"the robot's clock advanced {elapsed!r} s over {k + 1} "
                                     f"steps of {self.step_s:g} s: a clock that does not "
                                     "advance would run the ramp at once")
            if k == 0:
                first = np.flatnonzero(self.step[: self.n] == 0)[:BASELINE_SAMPLES]
                self.baseline = np.median(self.tac[first], axis=0)
            last = self.n - 1
            assert self.baseline is not None
            settled_features(self.tac[last], self.baseline, self.force_N[last], raw)
            self.settled_force.append(float(self.force_N[last]))
            stuck = self._stuck_force(k)
            if stuck:
                return FORCE_STUCK, stuck
            u = scale(raw)
            try:
                state, scores = predictor.step(u)
                state = int(state)
                scores = np.asarray(scores, dtype=np.float64).reshape(-1)
            except Exception as exc:
                return PREDICTOR_FAULT, f"{type(exc).__name__}: {exc}"
            if state not in (SLIDING, APPROPRIATE, EXCESSIVE) or not np.all(np.isfinite(scores)):
                return PREDICTOR_FAULT, f"predictor returned state={state!r}, scores={scores}"
            self.steps.append(StepRecord(k, force, float(self.force_N[last]),
                                         float(self.time_s[last]), u.copy(), state, scores))
            if state == EXCESSIVE:
                if k == 0 or self.steps[-2].predicted_next != APPROPRIATE:
                    return EXCESSIVE_BEFORE_APPROPRIATE, (
                        f"step {k} predicts excessive at the next step, but {force:g} N was "
                        "never predicted appropriate (the prediction went from sliding to "
                        f"excessive); holding {force:g} N, no appropriate level found")
                return EXCESSIVE_NEXT, (f"step {k} predicts excessive at the next step; "
                                        f"holding {force:g} N")
            if k == len(self.ladder) - 1:
                if state == SLIDING:
                    return SLIDING_AT_MAXIMUM, (f"sliding still predicted at the maximum "
                                                f"{force:g} N")
                if k > 0 and self.steps[-2].predicted_next == SLIDING:
                    # the prediction for the held level itself (made at step k - 1) is sliding
                    return SLIDING_AT_MAXIMUM, (f"the maximum {force:g} N was predicted "
                                                "sliding (only the step beyond it appropriate)")
                return REACHED_MAXIMUM, f"reached the maximum {force:g} N without excess"
        raise AssertionError("unreachable")

    def _stuck_force(self, k: int) -> str | None:
        """Measured force flat over ``stuck_steps`` steps while the command rose."""
        m = self.cfg.stuck_steps
        if m < 1 or k < m:
            return None
        window = self.settled_force[-(m + 1):]
        rise = self.ladder[k] - self.ladder[k - m]
        if rise > 0 and max(window) - min(window) < self.cfg.stuck_tolerance_N:
            return (f"force reading stuck near {window[-1]:.4g} N over {m} steps while the "
                    f"command rose {rise:.3g} N")
        return None

    # ------------------------------------------------------------- recording
    def to_trial(self, object_name: str, trial_id: str, ladder: tuple[float, ...],
                 result: ControlResult, camera_dir: str | Path | None,
                 extra: dict[str, Any] | None) -> Trial | None:
        if self.n == 0:
            return None
        n = self.n
        camera_path = None
        camera_error = None
        try:  # the ramp is over and the gripper holds: a failed video must not lose the run
            if self.frames and camera_dir is not None:
                camera_path = Path(camera_dir) / f"{object_name}-{trial_id}.mp4"
                write_mp4(camera_path, self.frames, self.frame_times)
            elif self.frames:
                folder = Path(tempfile.mkdtemp(prefix="graspstate-control-"))
                camera_path = write_mp4(folder / "camera.mp4", self.frames, self.frame_times)
        except (OSError, ValueError, RuntimeError) as exc:  # disk full, codec errors (PyAV)
            camera_path = None
            camera_error = (f"the camera video ({len(self.frames)} frames) could not be "
                            f"written: {type(exc).__name__}: {exc}")
        meta = dict(extra or {})
        meta["control"] = control_record(result)
        if camera_error is not None:
            meta["control"]["camera_error"] = camera_error
        trial = Trial(object=object_name, trial_id=trial_id, time_s=self.time_s[:n].copy(),
                      force_N=self.force_N[:n].copy(), step=self.step[:n].copy(),
                      tactile=self.tac[:n].copy(), tactile_units="raw_counts",
                      force_steps_N=ladder, notes=f"closed loop: {result.stop_reason}",
                      camera_path=camera_path, extra=meta)
        return trial.validate()


def control_record(result: ControlResult) -> dict[str, Any]:
    """JSON of the controller's own record (``trial.extra["control"]``)."""
    return {
        "format_version": CONTROL_FORMAT_VERSION,
        "chosen_force_N": result.chosen_force_N,
        "max_commanded_N": result.max_commanded_N,
        "stop_reason": result.stop_reason,
        "detail": result.detail,
        "faulted": result.faulted,
        "commands_N": [float(c) for c in result.commands_N],
        "clock_start_s": float(result.clock_start_s),
        "step_duration_s": result.step_duration_s,
        "step_duration_note": result.step_duration_note,
        "steps": [{
            "step": s.step, "commanded_N": s.commanded_N, "measured_N": s.measured_N,
            "t_s": s.t_s, "u": [float(v) for v in s.u],
            "predicted_next": s.predicted_next,
            "predicted_next_name": STATE_NAMES[s.predicted_next],
            "scores": [float(v) for v in s.scores],
        } for s in result.steps],
    }


__all__ = ["ACTUATOR_FAULT", "CLOCK_FAULT", "DEFAULT_STEP_DURATION_S",
           "EXCESSIVE_BEFORE_APPROPRIATE", "EXCESSIVE_NEXT", "FAULT_REASONS", "FORCE_STUCK",
           "INTERRUPTED", "PREDICTOR_FAULT", "REACHED_MAXIMUM", "SENSOR_FAULT",
           "SENSOR_TIMEOUT", "SLIDING_AT_MAXIMUM", "STEP_DURATION_TOLERANCE", "ControlResult",
           "ForceAdjuster", "StatePredictor", "StepRecord", "check_robot_parts",
           "control_record", "force_ladder", "held_step_duration", "settled_features"]

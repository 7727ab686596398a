"""``SimRobot``: the simulated rig behind the :mod:`graspstate.robot` protocols.

One object between the fingers of an HSR-like gripper with two XELA uSkin 4x4 fingertips
and a hand camera, stepped in simulated time. ``SimRobot`` itself is the :class:`Gripper`
and the :class:`Clock`; ``robot.tactile`` is the :class:`TactileSensor` and
``robot.camera`` the :class:`Camera` (the two ``read`` methods differ, so they are separate
objects; ``robot.gripper`` and ``robot.clock`` are the robot itself). Nothing happens
between calls: time passes only in ``sleep``, so a run is deterministic for a seed and a
sequence of calls.
"""

from __future__ import annotations

import math
import numbers
from dataclasses import dataclass
from typing import Any

import numpy as np

from graspstate.robot import TACTILE_SHAPE
from graspstate.sim.objects import ObjectParams, get_object
from graspstate.sim.physics import GripMechanics, TrialConditions, draw_conditions
from graspstate.sim.sensor import SensorUnit, TactileChannel, patch_loads

PHYSICS_DT_S = 0.01
FORCE_NOISE_SD_N = 0.006
FORCE_RESOLUTION_N = 0.001
_UNITS = (SensorUnit(0), SensorUnit(1))


@dataclass(frozen=True)
class ObjectState:
    """What a transport model needs to know about the object in the hand now."""

    name: str
    mass_kg: float
    friction: float                 # finger-object Coulomb coefficient of this trial
    grip_force_N: float             # normal force on the object (mean of the two fingers)
    commanded_force_N: float
    full_contact: bool              # both fingers flush, no visible gap
    onset_passed: bool              # deformation onset force exceeded (plastic flow began)
    damaged: bool                   # visible deformation past the object's threshold
    visible_deformation_mm: float
    plastic_dent_mm: float          # deepest permanent dent of the two sides

    @property
    def max_holding_load_N(self) -> float:
        """Tangential load two fingers hold before slipping: 2 mu F."""
        return 2.0 * self.friction * self.grip_force_N


class SimTactile:
    """The two fingertips of a :class:`SimRobot` (:class:`graspstate.robot.TactileSensor`)."""

    def __init__(self, robot: SimRobot) -> None:
        self._robot = robot

    def read(self) -> np.ndarray:
        r = self._robot
        out = np.stack([ch.read(r._tactile_noise) for ch in r._channels])
        assert out.shape == TACTILE_SHAPE
        return out


class SimCamera:
    """The hand camera of a :class:`SimRobot` (:class:`graspstate.robot.Camera`)."""

    def __init__(self, robot: SimRobot) -> None:
        self._robot = robot
        self._renderer: Any = None

    def read(self) -> tuple[np.ndarray, float]:
        r = self._robot
        if self._renderer is None:
            from graspstate.sim.render import Renderer
            self._renderer = Renderer(r.object, r.conditions, r.mechanics, r._camera_seed)
        return self._renderer.render(r.mechanics, r._camera_noise), r.now()


def check_seed(seed: Any, what: str = "seed") -> int:
    """``seed`` as an int: an integer >= 0 (NumPy integers too); else a ``ValueError``
    naming ``what`` and the value (5.7 was taken as 5, -1 reached NumPy's own error)."""
    if isinstance(seed, bool | np.bool_) or not isinstance(seed, numbers.Integral) \
            or int(seed) < 0:
        raise ValueError(f"{what} must be an integer >= 0, got {seed!r}")
    return int(seed)


class SimRobot:
    """Simulated gripper + tactile + camera on one object, deterministic for ``seed``.

    ``seed`` seeds everything through ``numpy.random.SeedSequence(seed)`` children: the trial's
    conditions (placement, tilt, stiffness, onset, friction), the tactile drift, the tactile
    and force noise and the camera noise.

    Determinism. The physics (and the tactile drift, which advances with it) ticks on a fixed
    grid of ``physics_dt_s`` that reads do not touch: the mechanics, the ground truth and the
    noise-free sensor state depend only on the seed, the commands and the sleeps. The sensor
    noise and the rendered image are deterministic for a seed and a given sequence of calls
    (the same commands, sleeps and reads), but not independent of the reads: each
    ``read_force`` / ``tactile.read`` / ``camera.read`` draws the next values of its own
    noise stream, so one extra read changes every later noise value of that sensor (not the
    physics), and the renderer places its static object layer where the object is at the
    first ``camera.read``. (Kept so: drawing noise per tick would change the data of every
    existing seed.)
    """

    def __init__(self, object_name: str | ObjectParams, *, seed: int,
                 physics_dt_s: float = PHYSICS_DT_S) -> None:
        self.object = object_name if isinstance(object_name, ObjectParams) \
            else get_object(object_name)
        self.seed = check_seed(seed, "SimRobot seed")
        ss = np.random.SeedSequence(self.seed)
        cond_ss, drift_l, drift_r, tac_noise, force_noise, cam = ss.spawn(6)
        self.conditions: TrialConditions = draw_conditions(self.object,
                                                           np.random.default_rng(cond_ss))
        self.mechanics = GripMechanics(self.object, self.conditions)
        self._channels = (TactileChannel(_UNITS[0], np.random.default_rng(drift_l)),
                          TactileChannel(_UNITS[1], np.random.default_rng(drift_r)))
        self._tactile_noise = np.random.default_rng(tac_noise)
        self._force_noise = np.random.default_rng(force_noise)
        self._camera_noise = np.random.default_rng(cam.spawn(1)[0])
        self._camera_seed = cam
        self.physics_dt_s = float(physics_dt_s)
        self._time = 0.0
        self._ticks = 0
        self.tactile = SimTactile(self)
        self.camera = SimCamera(self)
        self._update_contacts()

    # ------------------------------------------------------ Gripper / Clock
    @property
    def gripper(self) -> SimRobot:
        return self

    @property
    def clock(self) -> SimRobot:
        return self

    def apply_force(self, newtons: float) -> None:
        f = float(newtons)
        if not math.isfinite(f) or f < 0.0:
            raise ValueError(f"grip force must be finite and >= 0 N, got {newtons!r}")
        self.mechanics.command_N = f

    def read_force(self) -> float:
        m = self.mechanics
        value = m.reading_N + self.conditions.force_bias_N + self._force_noise.normal(
            0.0, FORCE_NOISE_SD_N)
        return round(value / FORCE_RESOLUTION_N) * FORCE_RESOLUTION_N

    def now(self) -> float:
        return self._time

    def sleep(self, seconds: float) -> None:
        """Let simulated time pass. The physics ticks on a fixed grid of ``physics_dt_s``
        (state held between ticks), so the physics does not depend on when sensors are read
        (their noise does: see the class doc). A negative ``seconds`` passes no time; a
        non-finite one is refused (``ValueError``)."""
        s = float(seconds)
        if not math.isfinite(s):
            raise ValueError(f"sleep needs a finite number of seconds, got {seconds!r}")
        target = self._time + max(0.0, s)
        dt = self.physics_dt_s
        while (self._ticks + 1) * dt <= target + 1e-9:
            self._ticks += 1
            self._tick(dt, self._ticks * dt)
        self._time = target

    # ------------------------------------------------------------- internals
    def _tick(self, dt: float, now: float) -> None:
        self.mechanics.advance(dt, now=now)
        self._update_contacts()
        for ch in self._channels:
            ch.advance(dt)

    def _update_contacts(self) -> None:
        m = self.mechanics
        centre = self.object.grasp_height_mm + self.conditions.height_offset_mm
        for ch, finger, force in ((self._channels[0], m.left, m.force_left_N),
                                  (self._channels[1], m.right, m.force_right_N)):
            ch.set_contact(patch_loads(force, m.approach(finger), finger.rows_y,
                                       finger.deficit_mm, centre,
                                       self.conditions.depth_offset_mm,
                                       self.object.depth_radius_mm, yielded=finger.onset,
                                       plastic_mm=finger.plastic_mm,
                                       crown_mm=finger.crown_gap_mm))

    # ------------------------------------------------------------ inspection
    @property
    def commanded_force_N(self) -> float:
        return self.mechanics.command_N

    def object_state(self) -> ObjectState:
        m = self.mechanics
        return ObjectState(
            name=self.object.name, mass_kg=self.object.mass_kg,
            friction=self.conditions.friction, grip_force_N=m.object_force_N,
            commanded_force_N=m.command_N, full_contact=m.full_contact,
            onset_passed=m.onset_passed,
            damaged=m.visible_deformation_mm >= self.object.visual_threshold_mm,
            visible_deformation_mm=m.visible_deformation_mm,
            plastic_dent_mm=max(m.left.plastic_mm, m.right.plastic_mm))

    def ground_truth(self) -> dict[str, Any]:
        """Physical ground truth of the episode so far (times None if not reached)."""
        m = self.mechanics
        return {
            "t_grasp_s": m.t_grasp_s,
            "t_deform_s": m.t_deform_s,
            "t_first_contact_s": m.t_first_contact_s,
            "t_onset_s": m.onset_time_s,
            "deformation_onset_force_N": self.conditions.onset_force_N,
            "friction": self.conditions.friction,
            "mass_kg": self.object.mass_kg,
            "seed": self.seed,
            "visual_threshold_mm": self.object.visual_threshold_mm,
            "max_visible_deformation_mm": m.max_visible_deformation_mm,
            "visible_deformation_mm": m.visible_deformation_mm,
            "plastic_dent_mm": [m.left.plastic_mm, m.right.plastic_mm],
            "conditions": self.conditions.to_json(),
        }

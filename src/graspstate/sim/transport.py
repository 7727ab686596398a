"""Simulated transport of a held object (paper §IV-C-3): lift, rotate 90°, move ~2 m, place.

The gripper holds the object between two parallel fingers, each pressing with the held grip
force ``F`` (N). Each contact can carry a tangential (friction) force up to ``mu * F``
(Coulomb, ``mu`` the finger-object coefficient), so the grasp can carry at most

    T_max = 2 * mu * F.

During the motion the object must be given the force ``m * (a(t) - g)`` (``g = (0, 0,
-9.81) m/s²``); the part of it that the contacts carry in shear is, conservatively, all of
it: ``T(t) = m * |a(t) - g|``. The object **slips** at the first time ``T(t) > T_max``. It is
**damaged** when the held force is at or past the object's deformation-onset force
``F_on`` (the force from which it deforms plastically), or when it was already pressed past
it before the transport. Transport succeeds when neither
happens.

The motion is four phases, each a trapezoidal (bang-coast-bang) velocity profile with a
speed and an acceleration limit: lift ``lift_m`` up, rotate the base by ``rotate_rad`` with
the object ``radius_m`` from the rotation axis (centripetal ``ω² r`` and tangential ``α r``
accelerations), drive ``move_m`` straight, and lower ``lift_m`` to place. The defaults are
HSR-like: base speed ≤ 0.22 m/s, arm lift 0.1 m/s.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

G = 9.81
PHASES = ("lift", "rotate", "move", "place")


@dataclass(frozen=True)
class TransportPlan:
    """Distances, speed and acceleration limits of the four motion phases."""

    lift_m: float = 0.10
    lift_speed_m_s: float = 0.10
    lift_accel_m_s2: float = 0.5
    rotate_rad: float = math.pi / 2
    rotate_speed_rad_s: float = 0.6
    rotate_accel_rad_s2: float = 1.0
    radius_m: float = 0.45
    move_m: float = 2.0
    move_speed_m_s: float = 0.22
    move_accel_m_s2: float = 0.3
    dt_s: float = 0.01

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


@dataclass(frozen=True)
class TransportOutcome:
    """What happened to the object during the transport."""

    success: bool
    slipped: bool
    damaged: bool
    slip_phase: str | None
    slip_time_s: float | None
    held_force_N: float
    capacity_N: float          # 2 * mu * F
    required_peak_N: float     # max_t m * |a(t) - g|
    margin: float              # capacity / required_peak (>= 1 holds)
    onset_force_N: float
    duration_s: float
    damage_rule: str = "held force >= onset"
    pressed_past_onset: bool = False
    max_visible_deformation_mm: float | None = None

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def trapezoid(distance: float, v_max: float, a_max: float, dt: float
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Time, velocity and acceleration of a rest-to-rest move of ``distance`` (>= 0).

    Accelerate at ``a_max`` to ``v_peak = min(v_max, sqrt(distance * a_max))``, coast, brake
    at ``a_max``; sampled every ``dt`` (the acceleration is piecewise constant).
    """
    if distance <= 0:
        return np.zeros(1), np.zeros(1), np.zeros(1)
    v_peak = min(v_max, math.sqrt(distance * a_max))
    t_acc = v_peak / a_max
    d_acc = 0.5 * a_max * t_acc**2
    t_coast = max(distance - 2 * d_acc, 0.0) / v_peak
    total = 2 * t_acc + t_coast
    t = np.arange(0.0, total + dt / 2, dt)
    acc = np.where(t < t_acc, a_max, np.where(t < t_acc + t_coast, 0.0, -a_max))
    acc[t >= total] = 0.0
    vel = np.clip(np.minimum(a_max * t, np.minimum(v_peak, a_max * (total - t))), 0.0, None)
    return t, vel, acc


def transport_profile(plan: TransportPlan = TransportPlan()
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World-frame object acceleration over the whole transport.

    Returns ``t`` (T,) seconds, ``accel`` (T, 3) m/s² and ``phase`` (T,) phase index into
    :data:`PHASES`. Heading starts along +x; the rotation turns it to +y.
    """
    times, accels, phases = [], [], []
    t0 = 0.0
    # lift: vertical
    t, _, a = trapezoid(plan.lift_m, plan.lift_speed_m_s, plan.lift_accel_m_s2, plan.dt_s)
    times.append(t0 + t)
    accels.append(np.column_stack([np.zeros_like(a), np.zeros_like(a), a]))
    phases.append(np.full(t.size, 0))
    t0 += t[-1] + plan.dt_s
    # rotate: object on a circle of radius r about the base axis, starting at angle 0
    t, w, alpha = trapezoid(plan.rotate_rad, plan.rotate_speed_rad_s, plan.rotate_accel_rad_s2,
                            plan.dt_s)
    theta = np.concatenate([[0.0], np.cumsum(0.5 * (w[1:] + w[:-1]) * np.diff(t))])
    radial = -(w**2) * plan.radius_m            # towards the axis
    tangential = alpha * plan.radius_m
    ax = radial * np.cos(theta) - tangential * np.sin(theta)
    ay = radial * np.sin(theta) + tangential * np.cos(theta)
    times.append(t0 + t)
    accels.append(np.column_stack([ax, ay, np.zeros_like(ax)]))
    phases.append(np.full(t.size, 1))
    t0 += t[-1] + plan.dt_s
    heading = plan.rotate_rad
    # move: straight along the new heading
    t, _, a = trapezoid(plan.move_m, plan.move_speed_m_s, plan.move_accel_m_s2, plan.dt_s)
    times.append(t0 + t)
    accels.append(np.column_stack([a * math.cos(heading), a * math.sin(heading),
                                   np.zeros_like(a)]))
    phases.append(np.full(t.size, 2))
    t0 += t[-1] + plan.dt_s
    # place: vertical down
    t, _, a = trapezoid(plan.lift_m, plan.lift_speed_m_s, plan.lift_accel_m_s2, plan.dt_s)
    times.append(t0 + t)
    accels.append(np.column_stack([np.zeros_like(a), np.zeros_like(a), -a]))
    phases.append(np.full(t.size, 3))
    return np.concatenate(times), np.vstack(accels), np.concatenate(phases)


def required_shear_N(mass_kg: float, accel: np.ndarray) -> np.ndarray:
    """``m * |a - g|`` per sample: the force the contacts must carry, (T,)."""
    gravity = np.array([0.0, 0.0, -G])
    return mass_kg * np.linalg.norm(np.asarray(accel) - gravity, axis=1)


def simulate_transport(held_force_N: float, *, mass_kg: float, friction: float,
                       onset_force_N: float, pressed_past_onset: bool = False,
                       plan: TransportPlan = TransportPlan()
                       ) -> TransportOutcome:
    """Carry the object held with ``held_force_N`` through ``plan``; see the module doc.

    ``pressed_past_onset``: the object was already pressed past its onset before the
    transport (e.g. a force overshoot during the ramp); it counts as damaged too.
    """
    for name, value in (("held_force_N", held_force_N), ("mass_kg", mass_kg),
                        ("friction", friction), ("onset_force_N", onset_force_N)):
        if not math.isfinite(value) or value < 0:
            raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    t, accel, phase = transport_profile(plan)
    need = required_shear_N(mass_kg, accel)
    capacity = 2.0 * friction * held_force_N
    over = np.flatnonzero(need > capacity)
    slipped = bool(over.size)
    damaged = held_force_N >= onset_force_N or bool(pressed_past_onset)
    peak = float(need.max())
    return TransportOutcome(
        success=not slipped and not damaged, slipped=slipped, damaged=damaged,
        slip_phase=PHASES[int(phase[over[0]])] if slipped else None,
        slip_time_s=float(t[over[0]]) if slipped else None,
        held_force_N=float(held_force_N), capacity_N=float(capacity),
        required_peak_N=peak, margin=float(capacity / peak) if peak > 0 else math.inf,
        onset_force_N=float(onset_force_N), duration_s=float(t[-1]))


def carry_on_robot(robot: Any, plan: TransportPlan = TransportPlan()
                   ) -> TransportOutcome:
    """Carry the object held by a simulated robot, stepping its physics through the motion.

    ``robot`` is a :class:`graspstate.sim.SimRobot` (anything with ``sleep(seconds)``,
    ``object_state()`` and ``ground_truth()``) holding its current command. At every sample
    of :func:`transport_profile` the robot's time advances by ``dt`` and the grip is read
    back: the normal force ``F(t)`` the fingers now press with (creep and plastic flow can
    lower it) gives the capacity ``2 mu F(t)``; the object slips at the first sample where
    ``m |a(t) - g|`` exceeds it. It is **damaged** when, at any moment of the episode (the
    ramp before the carry as well as the carry), its visible deformation reached the
    object's visual threshold (the simulator's ``ObjectState.damaged``: what a person sees
    as a dent). This covers plastic flow still growing after the ramp, and a dent made
    during the ramp that faded when the grip was lowered again (the robot's ground truth
    ``max_visible_deformation_mm``, when it has one: a person who saw the dent calls the
    grasp excessive). Pressing past the plastic onset force without a visible dent is
    reported (``pressed_past_onset``) but is not damage to the eye.
    """
    t, accel, phase = transport_profile(plan)
    state = robot.object_state()
    need = required_shear_N(state.mass_kg, accel)
    grip = np.empty(t.size)
    truth = robot.ground_truth()
    worst_dent = max(state.visible_deformation_mm,
                     float(truth.get("max_visible_deformation_mm", 0.0)))
    threshold = truth.get("visual_threshold_mm")
    damaged = state.damaged or (threshold is not None and worst_dent >= float(threshold))
    past_onset = state.onset_passed
    dt = float(np.median(np.diff(t))) if t.size > 1 else plan.dt_s
    for i in range(t.size):
        if i:
            robot.sleep(dt)
            state = robot.object_state()
        grip[i] = state.grip_force_N
        worst_dent = max(worst_dent, state.visible_deformation_mm)
        damaged = damaged or state.damaged
        past_onset = past_onset or state.onset_passed
    capacity = 2.0 * state.friction * grip
    over = np.flatnonzero(need > capacity)
    slipped = bool(over.size)
    peak = float(need.max())
    cap_min = float(capacity.min())
    onset = float(truth.get("deformation_onset_force_N", math.nan))
    return TransportOutcome(
        success=not slipped and not damaged, slipped=slipped, damaged=bool(damaged),
        slip_phase=PHASES[int(phase[over[0]])] if slipped else None,
        slip_time_s=float(t[over[0]]) if slipped else None,
        held_force_N=float(grip[0]), capacity_N=cap_min, required_peak_N=peak,
        margin=cap_min / peak if peak > 0 else math.inf, onset_force_N=onset,
        duration_s=float(t[-1]), damage_rule="visible deformation >= visual threshold",
        pressed_past_onset=bool(past_onset), max_visible_deformation_mm=float(worst_dent))


__all__ = ["PHASES", "TransportOutcome", "TransportPlan", "carry_on_robot",
           "required_shear_N", "simulate_transport", "transport_profile", "trapezoid"]

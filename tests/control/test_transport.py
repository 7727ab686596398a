"""Simulated transport: motion profiles against integration by hand, slip and damage rules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspstate.sim.transport import (
    G,
    TransportPlan,
    required_shear_N,
    simulate_transport,
    transport_profile,
    trapezoid,
)


@pytest.mark.parametrize("dist,v,a", [(2.0, 0.22, 0.3), (0.1, 0.1, 0.5), (0.01, 1.0, 0.5),
                                      (math.pi / 2, 0.6, 1.0)])
def test_trapezoid_covers_the_distance_within_limits(dist: float, v: float, a: float) -> None:
    dt = 1e-3
    t, vel, acc = trapezoid(dist, v, a, dt)
    assert vel.max() <= v + 1e-12 and np.abs(acc).max() <= a + 1e-12
    assert vel[0] == 0.0 and vel[-1] == pytest.approx(0.0, abs=a * dt)
    covered = float(np.sum(0.5 * (vel[1:] + vel[:-1]) * np.diff(t)))
    assert covered == pytest.approx(dist, rel=5e-3)
    # velocity is the integral of the acceleration
    vel_from_acc = np.concatenate([[0.0], np.cumsum(acc[:-1] * np.diff(t))])
    np.testing.assert_allclose(vel_from_acc, vel, atol=2 * a * dt)


def test_profile_ends_at_rest_facing_90_degrees() -> None:
    plan = TransportPlan(dt_s=1e-3)
    t, accel, phase = transport_profile(plan)
    assert set(np.unique(phase)) == {0, 1, 2, 3}
    move = phase == 2
    ax, ay = accel[move, 0], accel[move, 1]
    assert np.abs(ax).max() < 1e-9 and np.abs(ay).max() == pytest.approx(0.3)
    rot = phase == 1
    centripetal = plan.rotate_speed_rad_s**2 * plan.radius_m
    tangential = plan.rotate_accel_rad_s2 * plan.radius_m
    assert np.linalg.norm(accel[rot, :2], axis=1).max() <= math.hypot(centripetal,
                                                                     tangential) + 1e-9
    assert np.linalg.norm(accel[rot, :2], axis=1).max() >= centripetal - 1e-9
    # vertical motion returns to the start height: net integral of a_z dt twice is zero
    vz = np.cumsum(accel[:, 2]) * plan.dt_s
    assert abs(vz[-1]) < 1e-9
    assert t[-1] > 2.0 / plan.move_speed_m_s  # the 2 m drive alone takes > 9 s


def test_static_hold_matches_coulomb_by_hand() -> None:
    still = TransportPlan(lift_m=0, rotate_rad=0, move_m=0)
    m, mu = 0.1, 0.5
    f_min = m * G / (2 * mu)  # 2 mu F = m g
    assert simulate_transport(f_min * 1.001, mass_kg=m, friction=mu, onset_force_N=5,
                              plan=still).success
    out = simulate_transport(f_min * 0.999, mass_kg=m, friction=mu, onset_force_N=5, plan=still)
    assert out.slipped and not out.success and out.slip_phase == "lift"
    assert out.margin == pytest.approx(0.999, rel=1e-9)


def test_accelerations_need_more_grip_than_standing_still() -> None:
    m, mu = 0.05, 0.6
    _t, accel, _ = transport_profile()
    peak = required_shear_N(m, accel).max()
    assert peak == pytest.approx(m * (G + 0.5), rel=1e-9)  # lift's upward acceleration
    f_static = m * G / (2 * mu)
    out = simulate_transport(f_static * 1.02, mass_kg=m, friction=mu, onset_force_N=5)
    assert out.slipped and out.slip_phase == "lift"
    assert simulate_transport(peak / (2 * mu) * 1.001, mass_kg=m, friction=mu,
                              onset_force_N=5).success


def test_damage_at_or_past_onset() -> None:
    out = simulate_transport(0.8, mass_kg=0.01, friction=0.5, onset_force_N=0.8)
    assert out.damaged and not out.slipped and not out.success
    assert simulate_transport(0.79, mass_kg=0.01, friction=0.5, onset_force_N=0.8).success
    with pytest.raises(ValueError):
        simulate_transport(float("nan"), mass_kg=0.01, friction=0.5, onset_force_N=0.8)


class HeldObject:
    """A stand-in robot: constant friction and mass; grip and dent follow given functions."""

    def __init__(self, grip, dent, threshold=1.0, mass=0.05, mu=0.5) -> None:
        self.t, self.grip, self.dent, self.threshold = 0.0, grip, dent, threshold
        self.mass, self.mu = mass, mu

    def sleep(self, s: float) -> None:
        self.t += s

    def object_state(self):
        from types import SimpleNamespace

        d = self.dent(self.t)
        return SimpleNamespace(mass_kg=self.mass, friction=self.mu, grip_force_N=self.grip(self.t),
                               visible_deformation_mm=d, damaged=d >= self.threshold,
                               onset_passed=d > 0)

    def ground_truth(self):
        return {"deformation_onset_force_N": 0.7}


def test_carry_on_robot_with_constant_grip_equals_the_pure_rule() -> None:
    from graspstate.sim.transport import carry_on_robot

    for grip in (0.3, 0.6, 0.9):
        robot = HeldObject(lambda t, g=grip: g, lambda t: 0.0)
        got = carry_on_robot(robot)
        ref = simulate_transport(grip, mass_kg=0.05, friction=0.5, onset_force_N=5.0)
        assert (got.slipped, got.slip_phase) == (ref.slipped, ref.slip_phase)
        assert got.margin == pytest.approx(ref.margin)
        assert got.duration_s == pytest.approx(ref.duration_s)
        assert robot.t == pytest.approx(ref.duration_s, abs=0.02)  # the robot's time advanced


def test_carry_on_robot_sees_grip_loss_and_growing_dents() -> None:
    from graspstate.sim.transport import carry_on_robot

    # grip relaxes 0.04 N/s from 0.6 N; capacity 2 mu F = F falls below the weight
    # m g = 0.4905 N at t = (0.6 - 0.4905) / 0.04 = 2.74 s (by hand), after the lift
    relaxing = HeldObject(lambda t: max(0.6 - 0.04 * t, 0.2), lambda t: 0.0)
    out = carry_on_robot(relaxing)
    assert out.slipped and out.slip_phase == "rotate"
    assert out.slip_time_s == pytest.approx(2.74, abs=0.05)
    # a dent growing past the visual threshold during the carry is damage
    creeping = HeldObject(lambda t: 1.0, lambda t: 0.1 * t, threshold=1.0)
    out = carry_on_robot(creeping)
    assert out.damaged and not out.slipped and not out.success
    assert out.max_visible_deformation_mm >= 1.0 and out.pressed_past_onset


@pytest.mark.parametrize("obj", ["rice_ball", "sandwich", "paper_cup"])
def test_holding_the_last_appropriate_step_leaves_no_visible_dent(obj: str) -> None:
    """The last step a ramp labels appropriate is past the yield onset by design (the tactile
    precursor of the dent), so the dent keeps flowing while it is held; it must settle below
    the visual threshold, or the ground truth would call a force appropriate that visibly
    damages the object during the carry (the sandwich did, with a 0.9 mm yield flow)."""
    from graspstate.sim import SimRobot, get_object, trial_seed

    o = get_object(obj)
    for i in range(16):   # with a 0.9 mm sandwich flow, closed-loop seeds 9, 11, 12, 14 failed
        seed = trial_seed(11, obj, i, stream=1)
        ramp = SimRobot(o, seed=seed)
        deform = None
        for k in range(14):
            ramp.apply_force(0.1 * (k + 1))
            ramp.sleep(1.0)
            if ramp.mechanics.t_deform_s is not None:
                deform = k
                break
        assert deform is not None and deform >= 2
        held = SimRobot(o, seed=seed)
        for k in range(deform):        # up to the last appropriate step, then hold it
            held.apply_force(0.1 * (k + 1))
            held.sleep(1.0)
        held.sleep(12.0)
        assert held.object_state().visible_deformation_mm < o.visual_threshold_mm, (obj, i)


def test_a_dent_made_during_the_ramp_counts_after_the_grip_backs_off() -> None:
    """A controller that overshoots, dents the object, then lowers the grip until the dent
    fades below the visual threshold has still crushed it in a person's eyes."""
    from graspstate.sim import SimRobot, get_object
    from graspstate.sim.transport import carry_on_robot

    obj = get_object("rice_ball")
    robot = SimRobot(obj, seed=5)
    for k in range(14):
        robot.apply_force(0.1 * (k + 1))
        robot.sleep(1.0)
        if robot.object_state().damaged:
            break
    assert robot.object_state().damaged
    robot.apply_force(0.3)
    robot.sleep(4.0)
    now = robot.object_state()
    assert not now.damaged and now.visible_deformation_mm < obj.visual_threshold_mm
    out = carry_on_robot(robot)
    assert out.damaged and not out.success
    assert out.max_visible_deformation_mm >= obj.visual_threshold_mm

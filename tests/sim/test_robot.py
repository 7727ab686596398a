"""SimRobot implements the robot protocols, in simulated time, deterministically."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graspstate.robot import Camera, Clock, Gripper, TactileSensor, WallClock
from graspstate.sim import OBJECTS, SimRobot


def test_protocols_are_implemented() -> None:
    robot = SimRobot("sandwich", seed=3)
    assert isinstance(robot, Gripper) and isinstance(robot, Clock)
    assert isinstance(robot.gripper, Gripper) and isinstance(robot.clock, Clock)
    assert isinstance(robot.tactile, TactileSensor)
    assert isinstance(robot.camera, Camera)
    assert isinstance(WallClock(), Clock)
    assert not isinstance(robot.tactile, Gripper)


def test_time_passes_only_in_sleep() -> None:
    robot = SimRobot("paper_cup", seed=1)
    assert robot.now() == 0.0
    robot.read_force()
    robot.tactile.read()
    assert robot.now() == 0.0
    robot.sleep(0.25)
    robot.sleep(0.013)
    assert robot.now() == pytest.approx(0.263, abs=1e-12)
    frame, t = robot.camera.read()
    assert t == robot.now()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8


@pytest.mark.parametrize("bad", [float("nan"), -0.1, float("inf")])
def test_bad_force_command_is_refused(bad: float) -> None:
    robot = SimRobot("rice_ball", seed=0)
    with pytest.raises(ValueError, match="grip force"):
        robot.apply_force(bad)


def _episode(seed: int) -> tuple[np.ndarray, np.ndarray]:
    robot = SimRobot("rice_ball", seed=seed)
    forces, tactile = [], []
    for k in range(1, 15):
        robot.apply_force(0.1 * k)
        for _ in range(4):
            robot.sleep(0.25)
            forces.append(robot.read_force())
            tactile.append(robot.tactile.read())
    return np.array(forces), np.array(tactile)


def test_deterministic_for_a_seed_and_different_across_seeds() -> None:
    f1, t1 = _episode(5)
    f2, t2 = _episode(5)
    _, t3 = _episode(6)
    assert np.array_equal(f1, f2) and np.array_equal(t1, t2)
    assert not np.array_equal(t1, t3)


def test_force_reading_lags_and_is_noisy() -> None:
    robot = SimRobot("sandwich", seed=2)
    robot.apply_force(0.5)
    robot.sleep(0.02)
    early = robot.read_force()
    robot.sleep(1.5)
    settled = [robot.read_force() for _ in range(50)]
    assert early < 0.3                      # a 0.12 s drive lag: far from 0.5 N after 20 ms
    assert abs(np.mean(settled) - 0.5) < 0.04
    assert np.std(settled) > 0.002          # noise, not a constant


def test_object_state_follows_the_grip() -> None:
    robot = SimRobot("paper_cup", seed=4)
    start = robot.object_state()
    assert start.mass_kg == OBJECTS["paper_cup"].mass_kg
    assert start.grip_force_N == 0.0 and not start.full_contact and not start.damaged
    for k in range(1, 15):
        robot.apply_force(0.1 * k)
        robot.sleep(1.0)
    end = robot.object_state()
    assert end.full_contact and end.onset_passed and end.damaged
    assert end.plastic_dent_mm > 0.0
    assert math.isclose(end.max_holding_load_N, 2 * end.friction * end.grip_force_N)
    gt = robot.ground_truth()
    assert 0.0 < gt["t_grasp_s"] < gt["t_deform_s"] < 14.0


def _read_sequence(extra_read_at: int | None) -> dict:
    """A ramp with one reading of force, tactile and camera per step; ``extra_read_at``: the
    step at which each sensor is read once more (discarded) before its regular read."""
    robot = SimRobot("sandwich", seed=7)
    out: dict = {"force": [], "tactile": [], "frames": [], "states": [], "drift": []}
    for k in range(1, 15):
        robot.apply_force(0.1 * k)
        robot.sleep(0.63)
        if k == extra_read_at:
            robot.read_force()
            robot.tactile.read()
            robot.camera.read()
        out["force"].append(robot.read_force())
        out["tactile"].append(robot.tactile.read())
        out["frames"].append(robot.camera.read()[0])
        robot.sleep(0.37)
        out["states"].append(robot.object_state())
        out["drift"].append([(ch.drift.copy(), ch.wander.copy(), ch.creep.copy())
                             for ch in robot._channels])
    out["ground_truth"] = robot.ground_truth()
    return out


def test_physics_ignores_reads_and_noise_follows_the_call_sequence() -> None:
    """What docs/simulator.md ("The ramp") and SimRobot's doc say: the physics, the ground
    truth and the noise-free sensor state do not depend on reads; the readings are the same
    for the same sequence of calls; one extra read changes the later noise values (kept:
    changing it would change every existing seed's data)."""
    base = _read_sequence(None)
    again = _read_sequence(None)
    extra = _read_sequence(3)
    extra_again = _read_sequence(3)
    for a, b in ((base, again), (extra, extra_again)):         # same calls, same readings
        assert a["force"] == b["force"]
        assert np.array_equal(a["tactile"], b["tactile"])
        assert np.array_equal(a["frames"], b["frames"])
    # physics and ground truth: identical with the extra read
    assert base["ground_truth"] == extra["ground_truth"]
    assert base["ground_truth"]["t_grasp_s"] is not None
    assert base["states"] == extra["states"]
    for a, b in zip(base["drift"], extra["drift"], strict=True):
        for (d1, w1, c1), (d2, w2, c2) in zip(a, b, strict=True):
            assert np.array_equal(d1, d2) and np.array_equal(w1, w2) and np.array_equal(c1, c2)
    # readings: the same up to the extra read, different noise after it
    cut = 2                                    # regular reads before step 3's extra read
    assert base["force"][:cut] == extra["force"][:cut]
    assert np.array_equal(base["tactile"][:cut], extra["tactile"][:cut])
    assert np.array_equal(base["frames"][:cut], extra["frames"][:cut])
    assert base["force"][cut:] != extra["force"][cut:]
    for later_a, later_b in zip(base["tactile"][cut:], extra["tactile"][cut:], strict=True):
        assert not np.array_equal(later_a, later_b)
    assert not all(np.array_equal(a, b) for a, b in zip(base["frames"][cut:],
                                                        extra["frames"][cut:], strict=True))


def test_ground_truth_max_visible_deformation_is_the_maximum() -> None:
    """``max_visible_deformation_mm`` is the deepest visible dent of the episode so far, not
    the current one: after the grip is released the elastic part of the dent recovers."""
    robot = SimRobot("sandwich", seed=3)
    peak = 0.0
    for k in range(1, 15):
        robot.apply_force(0.1 * k)
        for _ in range(10):
            robot.sleep(0.1)
            peak = max(peak, robot.mechanics.visible_deformation_mm)
    robot.apply_force(0.1)
    robot.sleep(3.0)
    gt = robot.ground_truth()
    now = robot.object_state().visible_deformation_mm
    assert now < peak - 1.0                                   # the grip let go
    assert gt["max_visible_deformation_mm"] == pytest.approx(peak, abs=1e-9)
    assert gt["visible_deformation_mm"] == now


@pytest.mark.parametrize("bad", [float("nan"), float("inf")])
def test_bad_sleep_is_refused(bad: float) -> None:
    """A non-finite sleep is refused (``inf`` looped forever, NaN passed no time silently);
    the clock and the physics stay where they were."""
    robot = SimRobot("rice_ball", seed=0)
    robot.sleep(0.5)
    with pytest.raises(ValueError, match="sleep"):
        robot.sleep(bad)
    assert robot.now() == 0.5


def test_the_object_does_not_move_before_a_finger_touches_it():
    # the table shift was solved at the quasi-static stroke (fingers deep in the object)
    # before the free-closing limit: seed-0 paper cups slid 0.86-1.30 mm untouched
    from graspstate.sim import trial_seed

    robot = SimRobot("paper_cup", seed=trial_seed(0, "paper_cup", 0))
    m = robot.mechanics
    untouched = 0.0
    robot.apply_force(0.1)
    while m.force_left_N <= 0.0 and m.force_right_N <= 0.0:
        x = m.object_x_mm
        robot.sleep(0.01)
        if m.force_left_N <= 0.0 and m.force_right_N <= 0.0:
            untouched += abs(m.object_x_mm - x)
        assert m.time_s < 5.0
    assert untouched == 0.0


@pytest.mark.parametrize("seed", [-1, 5.7, True, "3"])
def test_a_seed_that_is_no_integer_at_least_0_is_named(seed) -> None:
    # 5.7 was taken as 5 and -1 reached NumPy's unnamed "expected non-negative integer"
    from graspstate.sim import SimRobot, simulate_trial

    with pytest.raises(ValueError, match=r"SimRobot seed must be an integer >= 0, got "):
        SimRobot("rice_ball", seed=seed)
    with pytest.raises(ValueError, match=r"seed must be an integer >= 0"):
        simulate_trial("rice_ball", seed=seed, trial_id="t", render=False)
    assert SimRobot("rice_ball", seed=np.int64(3)).seed == 3

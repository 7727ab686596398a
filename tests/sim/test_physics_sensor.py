"""Mechanics and sensor model: properties a robotics researcher would check first."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from graspstate.features import clean_tactile, tactile_displacement, trial_states
from graspstate.sim import OBJECTS, PAPER_OBJECTS, SimRobot, simulate_trial, trial_seed
from graspstate.sim.geometry import Shape, signed_distance, surface_profile
from graspstate.sim.sensor import A_SAT, hall_response, spread_matrix, taxel_positions
from graspstate.states import APPROPRIATE, EXCESSIVE, SLIDING


@pytest.mark.parametrize("obj", [o for o in OBJECTS if o not in PAPER_OBJECTS])
def test_extra_objects_have_all_three_states(obj: str) -> None:
    grasp, deform = [], []
    for i in range(4):
        t = simulate_trial(obj, seed=trial_seed(0, obj, i), trial_id=f"t{i}", render=False)
        s = trial_states(t)
        assert s is not None and {SLIDING, APPROPRIATE, EXCESSIVE} <= set(s.tolist())
        grasp.append(int(np.argmax(s == APPROPRIATE)))
        deform.append(int(np.argmax(s == EXCESSIVE)))
    assert len(set(grasp)) >= 2 and len(set(deform)) >= 2


def test_nearer_finger_feels_the_object_first() -> None:
    """Off-centre placement: the finger with the smaller gap is the first whose tactile
    rises (left = fingertip 0, right = fingertip 1)."""
    checked = 0
    for seed in range(12):
        robot = SimRobot("rice_ball", seed=seed)
        m = robot.mechanics
        gaps = (m.gap_to_surface(m.left), m.gap_to_surface(m.right))
        if abs(gaps[0] - gaps[1]) < 0.8:
            continue
        near = int(np.argmin(gaps))
        rest = robot.tactile.read()[:, :, 2].mean(axis=1)
        first = None
        for k in range(1, 15):
            robot.apply_force(0.1 * k)
            for _ in range(20):
                robot.sleep(0.05)
                rise = robot.tactile.read()[:, :, 2].mean(axis=1) - rest
                if first is None and rise.max() > 150:
                    first = int(np.argmax(rise))
        assert first == near, (seed, gaps)
        checked += 1
    assert checked >= 3


def test_tactile_creeps_up_at_constant_force() -> None:
    robot = SimRobot("sponge_cake", seed=1)
    rest = robot.tactile.read()[:, :, 2].mean()
    robot.apply_force(0.8)
    robot.sleep(0.5)
    early = np.mean([robot.tactile.read()[:, :, 2].mean() for _ in range(5)]) - rest
    robot.sleep(4.0)
    late = np.mean([robot.tactile.read()[:, :, 2].mean() for _ in range(5)]) - rest
    assert late > early * 1.02 and late > 0


def test_patch_grows_with_force() -> None:
    robot = SimRobot("rice_ball", seed=2)
    rest = robot.tactile.read()
    active = []
    for k in range(1, 15):
        robot.apply_force(0.1 * k)
        robot.sleep(1.0)
        rise = robot.tactile.read()[:, :, 2] - rest[:, :, 2]
        active.append(int((rise > 300).sum()))
    # it grows from nothing until the patch covers both pads (the response saturates)
    assert active[0] == 0 and any(0 < a < 32 for a in active) and active[-1] == 32
    assert active.index(32) > active.index(next(a for a in active if a > 0))
    assert all(b >= a - 1 for a, b in itertools.pairwise(active))


def test_hall_response_saturates() -> None:
    gain = np.ones(5)
    loads = np.array([0.0, 0.01, 0.05, 0.2, 5.0])
    r = hall_response(loads, gain)
    assert r[0] == 0 and np.all(np.diff(r) > 0) and r[-1] <= A_SAT
    assert r[-1] > 0.99 * A_SAT                                   # saturated
    assert (r[2] - r[1]) / 0.04 > (r[3] - r[2]) / 0.15            # concave
    assert np.all(hall_response(np.array([-1.0]), np.ones(1)) == 0)


def test_skin_spreading_conserves_interior_load() -> None:
    g = spread_matrix()
    assert g.shape == (16, 256) and np.all(g >= 0)
    sums = g.sum(axis=0).reshape(16, 16)
    assert sums[6:10, 6:10].min() > 0.97                            # centre: nothing lost
    assert sums[0, 0] < 0.7                                         # corner: leaks off the pad
    pos = taxel_positions()
    assert pos[0, 0] > 0 and pos[0, 1] < 0                          # taxel 1 top-left
    assert pos[3, 1] > 0 and pos[12, 0] < 0


def test_cleaning_has_negative_values_to_clip() -> None:
    t = simulate_trial("paper_cup", seed=trial_seed(0, "paper_cup", 1), trial_id="t",
                       render=False)
    z = tactile_displacement(t)[:, :, :, 2]
    first = np.flatnonzero(t.step == 1)[0]
    assert (z[:first] < 0).mean() > 0.3                             # drift below rest
    assert np.all(clean_tactile(z) >= 0)


def test_outline_and_profile_agree() -> None:
    shape = Shape("rounded_box", width=40.0, height=60.0, corner_radius=5.0)
    rows = np.array([10.0, 30.0, 50.0, 70.0])
    prof = surface_profile(shape, rows, side=1, tilt_rad=0.0)
    assert prof[:3] == pytest.approx([20.0, 20.0, 20.0], abs=0.05) and np.isnan(prof[3])
    assert signed_distance(shape, np.array([0.0]), np.array([30.0]))[0] == pytest.approx(-20.0)
    assert signed_distance(shape, np.array([25.0]), np.array([30.0]))[0] == pytest.approx(5.0)


def test_custom_force_ladder() -> None:
    steps = (0.2, 0.4, 0.6, 0.8, 1.0, 1.2)
    t = simulate_trial("sandwich", seed=5, trial_id="t", render=False, force_steps_N=steps)
    assert t.n_steps == 6 and t.force_steps_N == steps
    assert abs(t.force_N[t.step == 5][-10:].mean() - 1.2) < 0.06


def test_commanded_force_reaches_the_object() -> None:
    """The force loop compensates the linkage spring: the settled grip is G times the command
    (G the trial's drive gain), not the command minus the spring."""
    robot = SimRobot("sandwich", seed=trial_seed(0, "sandwich", 0))
    for k in range(1, 9):
        robot.apply_force(0.1 * k)
        robot.sleep(1.0)
    grip = robot.object_state().grip_force_N
    gain = robot.conditions.drive_gain
    assert abs(grip - 0.8 * gain) < 0.03, (grip, gain)


@pytest.mark.parametrize("obj", PAPER_OBJECTS)
def test_grasp_and_deformation_have_precursors(obj: str) -> None:
    """The skin dome flattens after the surface reaches the pad edges, so t_grasp comes after
    that contact; the yield (onset) comes before the dent is visible."""
    for i in range(4):
        t = simulate_trial(obj, seed=trial_seed(0, obj, i), trial_id="t", render=False)
        gt = t.ground_truth
        assert gt is not None
        assert gt["t_first_contact_s"] < gt["t_grasp_s"]
        assert gt["t_onset_s"] < gt["t_deform_s"], (obj, i, gt["t_onset_s"], gt["t_deform_s"])


"""Recorded ramp trials: validity, determinism, ground truth from the physics, seeds."""

from __future__ import annotations

import zlib
from pathlib import Path

import numpy as np
import pytest

from graspstate.data.trial import Trial, trials_equal
from graspstate.features import labels_from_times, step_times, trial_states
from graspstate.sim import (
    FRESH_STREAM,
    OBJECTS,
    PAPER_OBJECTS,
    SimRobot,
    simulate_dataset,
    simulate_trial,
    trial_seed,
)
from graspstate.sim.physics import GAP_VISIBLE_MM
from graspstate.states import APPROPRIATE, EXCESSIVE, SLIDING


def test_trials_are_valid_raw_count_ramps(paper_trials: dict[str, list[Trial]]) -> None:
    for trials in paper_trials.values():
        for t in trials:
            t.validate()
            assert t.tactile_units == "raw_counts" and t.n_steps == 14
            assert t.camera_path is None
            assert np.all(t.tactile == np.rint(t.tactile))          # integer counts
            ann = t.human_annotation
            assert ann is not None and ann.author == "simulator" and ann.is_human


def test_same_seed_same_trial_other_seed_other_trial() -> None:
    a = simulate_trial("sandwich", seed=11, trial_id="trial_01", render=False)
    b = simulate_trial("sandwich", seed=11, trial_id="trial_01", render=False)
    c = simulate_trial("sandwich", seed=12, trial_id="trial_01", render=False)
    assert trials_equal(a, b, compare_created_at=False)
    assert a.extra == b.extra
    assert not trials_equal(a, c, compare_created_at=False)


def test_every_trial_has_all_three_states_and_boundaries_move(
        paper_trials: dict[str, list[Trial]]) -> None:
    for obj, trials in paper_trials.items():
        grasp, deform = [], []
        for t in trials:
            states = trial_states(t)
            assert states is not None
            assert {SLIDING, APPROPRIATE, EXCESSIVE} <= set(states.tolist()), (obj, t.trial_id)
            assert np.all(np.diff(states) >= 0)                         # in order
            grasp.append(int(np.argmax(states == APPROPRIATE)))
            deform.append(int(np.argmax(states == EXCESSIVE)))
        # each object's boundaries move between trials, by at most three steps; the paper
        # cup's grasp is the exception: its thin wall conforms to the pads within step 2 in
        # every trial (seeds 0-3), so only its deformation moves
        moving = [grasp, deform] if obj != "paper_cup" else [deform]
        for steps in moving:
            assert 1 <= max(steps) - min(steps) <= 3, (obj, grasp, deform)
        assert max(grasp) - min(grasp) <= 3, (obj, grasp)


def test_annotation_and_ground_truth_agree(paper_trials: dict[str, list[Trial]]) -> None:
    for trials in paper_trials.values():
        for t in trials:
            gt = t.ground_truth
            ann = t.human_annotation
            assert gt is not None and ann is not None
            assert ann.t_grasp_s == pytest.approx(gt["t_grasp_s"], abs=1e-6)
            assert ann.t_deform_s == pytest.approx(gt["t_deform_s"], abs=1e-6)
            states = labels_from_times(step_times(t), ann.t_grasp_s, ann.t_deform_s)
            assert int(np.argmax(states == APPROPRIATE)) == gt["grasp_step"]
            assert int(np.argmax(states == EXCESSIVE)) == gt["deform_step"]
            lo, hi = gt["appropriate_force_N"]
            assert lo == t.force_steps_N[gt["grasp_step"]]
            assert hi == t.force_steps_N[gt["deform_step"] - 1]
            assert gt["mass_kg"] == OBJECTS[t.object].mass_kg
            assert gt["t_onset_s"] is not None and gt["t_onset_s"] < t.duration_s


@pytest.mark.parametrize("obj", PAPER_OBJECTS)
def test_ground_truth_times_are_the_first_physical_crossings(obj: str) -> None:
    """Re-run the physics tick by tick: just before t_grasp a finger still shows a gap (or
    does not press), from t_grasp on both are flush; the dent reaches the visual threshold
    at t_deform and not before."""
    seed = trial_seed(0, obj, 0)
    trial = simulate_trial(obj, seed=seed, trial_id="trial_01", render=False)
    gt = trial.ground_truth
    assert gt is not None
    robot = SimRobot(obj, seed=seed)
    m = robot.mechanics
    seen_grasp = seen_deform = False
    for k, f in enumerate(trial.force_steps_N):
        robot.apply_force(f)
        for _ in range(100):
            robot.sleep(0.01)
            t = robot.now()
            in_contact = (m.force_left_N > 0 and m.force_right_N > 0
                          and max(m.visible_gap_mm(m.left), m.visible_gap_mm(m.right))
                          <= GAP_VISIBLE_MM)
            if not seen_grasp:
                assert in_contact == (t >= gt["t_grasp_s"] - 1e-9), (k, t)
                seen_grasp = in_contact
            if seen_grasp and not seen_deform:
                dented = m.visible_deformation_mm >= OBJECTS[obj].visual_threshold_mm
                assert dented == (t >= gt["t_deform_s"] - 1e-9), (k, t)
                seen_deform = dented
    assert seen_grasp and seen_deform


def test_fresh_stream_never_reuses_dataset_seeds() -> None:
    dataset = {trial_seed(s, o, i) for s in range(3) for o in OBJECTS for i in range(8)}
    fresh = {trial_seed(s, o, i, stream=FRESH_STREAM) for s in range(3) for o in OBJECTS
             for i in range(8)}
    assert len(dataset) == 3 * len(OBJECTS) * 8
    assert not dataset & fresh
    assert all(0 <= s < 2 ** 63 for s in dataset | fresh)


def _masked_trial_seed(seed: int, name: str, index: int, stream: int = 0) -> tuple[int, tuple]:
    """The formula before seeds were passed whole (masked to 32 bits): its result and entropy."""
    ss = np.random.SeedSequence([int(seed) & 0xFFFFFFFF, zlib.crc32(name.encode("utf-8")),
                                 int(index), int(stream)])
    value = int(ss.generate_state(2, dtype=np.uint32).astype(np.uint64)
                @ np.array([1 << 32, 1], dtype=np.uint64) % np.uint64(2 ** 63))
    return value, tuple(ss.entropy)


@pytest.mark.parametrize("seed", [0, 1, 7, 12345, 2 ** 31, 2 ** 32 - 1])
def test_seeds_below_2_32_keep_their_trial_seeds(seed: int) -> None:
    for name in OBJECTS:
        for i in (0, 3):
            for stream in (0, FRESH_STREAM):
                old, entropy = _masked_trial_seed(seed, name, i, stream)
                assert trial_seed(seed, name, i, stream=stream) == old
                assert entropy == (seed, zlib.crc32(name.encode("utf-8")), i, stream)


def test_large_seeds_are_not_folded_onto_small_ones() -> None:
    seeds = [0, 1, 2 ** 32 - 1, 2 ** 32, 2 ** 32 + 1, 2 ** 33, 2 ** 64 + 5]
    values = {trial_seed(s, "sandwich", 0) for s in seeds}
    assert len(values) == len(seeds)
    assert all(0 <= v < 2 ** 63 for v in values)


@pytest.mark.parametrize("seed", [-1, -2 ** 32])
def test_negative_seeds_are_refused(seed: int, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=f"seed.*{seed}"):
        trial_seed(seed, "sandwich", 0)
    with pytest.raises(ValueError, match=f"seed.*{seed}"):
        simulate_dataset(tmp_path / "DS", objects=("sandwich",), n_trials=1, seed=seed,
                         render=False)
    assert not (tmp_path / "DS").exists()

"""The hand-camera frames show what the annotation definitions refer to, measured on the
pixels of the written MP4: a gap before t_grasp that is gone at t_grasp, and an outline that
bulges past the fingers after t_deform, growing with force (objects whose colours differ from
the wall, so a colour test can find the outline), and creases on the buckled cup wall."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from graspstate.data.camera import read_frame_times
from graspstate.data.trial import Trial
from graspstate.sim import OBJECTS, simulate_trial, trial_seed
from graspstate.sim.contact_sheet import key_frames
from graspstate.sim.physics import PAD_SIZE_MM
from graspstate.sim.render import FINGER_HALF_MM, HEIGHT, PX_PER_MM, TABLE_ROW, WIDTH


def _row(y_mm: float) -> int:
    return round(TABLE_ROW - y_mm * PX_PER_MM - 0.5)


def _wall_mask(frame: np.ndarray, row: int, reference: np.ndarray) -> np.ndarray:
    return np.abs(frame[row].astype(float) - reference).sum(axis=1) < 30.0


@pytest.fixture(scope="module", params=["sandwich", "sponge_cake"])
def rendered(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory
             ) -> Trial:
    obj = request.param
    return simulate_trial(obj, seed=trial_seed(0, obj, 0), trial_id="trial_01", render=True,
                          video_dir=tmp_path_factory.mktemp(obj))


def test_video_matches_the_trial_clock(rendered: Trial) -> None:
    assert rendered.camera_path is not None and Path(rendered.camera_path).is_file()
    times = read_frame_times(rendered.camera_path)
    assert len(times) >= 10 * rendered.duration_s                   # >= 10 fps
    assert times[0] >= 0.0 and times[-1] <= rendered.duration_s + 0.1
    frames = key_frames(rendered)
    assert frames[0][1].shape == (HEIGHT, WIDTH, 3)


def test_gap_before_grasp_closes_at_grasp_and_outline_bulges_after_deform(
        rendered: Trial) -> None:
    gt = rendered.ground_truth
    assert gt is not None
    cond = rendered.extra["simulator"]["conditions"]
    pad_y = OBJECTS[rendered.object].grasp_height_mm + cond["height_offset_mm"]
    pad_row = _row(pad_y)
    above_fingers = _row(pad_y + FINGER_HALF_MM + 1.5)
    (t0, before), (t1, at_grasp), (t2, at_deform), (t3, end) = key_frames(rendered)
    eps = 1e-6                                                      # ms frame times
    assert t0 < gt["t_grasp_s"] <= t1 + eps and t1 < gt["t_deform_s"] <= t2 + eps and t2 < t3
    # the wall colour, sampled at the image edges above the fingers (no object there)
    ref_row = _row(pad_y + PAD_SIZE_MM)
    reference = np.median(np.r_[before[ref_row, 2:12], before[ref_row, -12:-2]], axis=0)

    def gap_px(frame: np.ndarray) -> int:
        return int(_wall_mask(frame, pad_row, reference).sum())

    def width_px(frame: np.ndarray) -> int:
        """Longest run of non-wall pixels on the row just above the fingers: the object."""
        solid = np.r_[False, ~_wall_mask(frame, above_fingers, reference), False]
        edges = np.flatnonzero(np.diff(solid.astype(int)))
        return int((edges[1::2] - edges[::2]).max())

    assert gap_px(before) >= 3
    assert gap_px(at_grasp) <= 1 and gap_px(end) == 0
    assert abs(width_px(at_grasp) - width_px(before)) <= 1          # no deformation yet
    assert width_px(at_deform) >= width_px(at_grasp) + 2            # dents appear ...
    assert width_px(end) >= width_px(at_deform) + 2                 # ... and grow with force


def test_cup_wall_creases_after_deformation(tmp_path: Path) -> None:
    trial = simulate_trial("paper_cup", seed=trial_seed(0, "paper_cup", 0), trial_id="trial_01",
                           render=True, video_dir=tmp_path)
    cond = trial.extra["simulator"]["conditions"]
    pad_y = OBJECTS["paper_cup"].grasp_height_mm + cond["height_offset_mm"]
    rows = slice(_row(pad_y + FINGER_HALF_MM + 8.0), _row(pad_y + FINGER_HALF_MM + 1.0))
    (_, before), (_, at_grasp), (_, _at_deform), (_, end) = key_frames(trial)

    def darkened(a: np.ndarray, b: np.ndarray) -> int:
        """Pixels just above the fingers that got clearly darker from frame a to frame b."""
        drop = a[rows].astype(int).sum(axis=2) - b[rows].astype(int).sum(axis=2)
        return int((drop > 60).sum())

    assert darkened(before, at_grasp) <= 10
    assert darkened(at_grasp, end) >= 40

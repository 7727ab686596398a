from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from graspstate.data.store import Dataset
from graspstate.features import labels_from_times, step_times, trial_states
from graspstate.supervisor.backends.heuristic import (
    DEFAULT_DEFORM_CHANGE,
    DEFAULT_GRASP_LEVEL,
    FrameSignals,
    HeuristicBackend,
    calibrate,
    crossing_level,
    first_crossing,
    predict,
)
from graspstate.supervisor.prompt import LabelRequest, Reference
from graspstate.supervisor.runner import video_ref
from graspstate.supervisor.schema import parse_label
from graspstate.video import Composite, ensure_composites


def _request(ds: Dataset, obj: str, target: str, refs: list[str]) -> LabelRequest:
    comps = ensure_composites(ds, obj)
    parts = []
    for r in refs:
        h = ds.load(obj, r).human_annotation
        parts.append(Reference(video_ref(r, comps[r]), h.t_grasp_s, h.t_deform_s))
    return LabelRequest(obj, video_ref(target, comps[target]), tuple(parts))


@pytest.mark.parametrize("obj", ["rice_ball", "paper_cup"])
def test_two_references_reproduce_the_human_steps(template_ds: Path, obj: str) -> None:
    ds = Dataset(template_ds)
    backend = HeuristicBackend()
    for target in ("trial_2", "trial_3"):
        trial = ds.load(obj, target)
        lab = parse_label(backend.generate(_request(ds, obj, target, ["trial_0", "trial_1"])).text,
                          trial.duration_s)
        pred = labels_from_times(step_times(trial), lab.t_grasp_s, lab.t_deform_s)
        assert np.array_equal(pred, trial_states(trial, trial.human_annotation))


def test_zero_shot_finds_contact_with_default_thresholds(template_ds: Path) -> None:
    ds = Dataset(template_ds)
    trial = ds.load("rice_ball", "trial_2")
    reply = HeuristicBackend().generate(_request(ds, "rice_ball", "trial_2", []))
    lab = parse_label(reply.text, trial.duration_s)
    assert "defaults" in lab.reasoning
    human = trial.human_annotation
    assert abs(lab.t_grasp_s - human.t_grasp_s) <= 0.1 + 1e-9   # one camera frame
    assert lab.t_grasp_s <= lab.t_deform_s <= trial.duration_s
    again = HeuristicBackend().generate(_request(ds, "rice_ball", "trial_2", []))
    assert again == reply                                          # deterministic


def test_runs_from_the_composite_files_alone(template_ds: Path, tmp_path: Path) -> None:
    """No dataset, no trial, no ground truth: only the MP4s and their layout sidecars."""
    ds = Dataset(template_ds)
    req = _request(ds, "paper_cup", "trial_3", ["trial_0", "trial_1"])
    expected = HeuristicBackend().generate(req).text
    moved = []
    for v in (req.target, *(r.video for r in req.references)):
        for p in (v.path, v.meta_path):
            shutil.copy(p, tmp_path / p.name)
        comp = Composite.load(tmp_path / v.meta_path.name)
        moved.append(video_ref(v.trial_id, comp))
    req2 = LabelRequest(req.object, moved[0], tuple(
        Reference(m, r.t_grasp_s, r.t_deform_s) for m, r in zip(moved[1:], req.references,
                                                                strict=True)))
    assert HeuristicBackend().generate(req2).text == expected


def _signals(tactile: list[float], change_after: list[float]) -> FrameSignals:
    """Frames at 0.1 s; camera grey frames whose change since any frame is |a_i - a_g|."""
    t = np.arange(len(tactile)) * 0.1
    gray = np.asarray(change_after, dtype=float)[:, None, None] * np.ones((1, 2, 2))
    return FrameSignals(t, np.asarray(tactile, dtype=float), gray)


def test_crossing_level_and_first_crossing() -> None:
    s = np.array([0.0, 0.0, 0.2, 0.4, 0.6])
    assert crossing_level(s, 2) == pytest.approx(0.1)
    assert crossing_level(s, 0) == 0.0
    assert first_crossing(s, 0.3) == 3
    assert first_crossing(s, 0.3, start=4) == 4
    assert first_crossing(s, 0.9) is None


def test_calibration_without_references_uses_the_documented_defaults() -> None:
    cal = calibrate([])
    assert (cal.grasp_level, cal.deform_signal, cal.deform_level) == (
        DEFAULT_GRASP_LEVEL, "camera", DEFAULT_DEFORM_CHANGE)


def test_leave_one_out_picks_the_signal_that_agrees_across_references() -> None:
    # deformation at frame 6 in ref A and frame 4 in ref B; the camera shows it (jump to 0.5)
    # in both, the tactile level at the onset differs (0.6 vs 0.3)
    tac = [0, 0, 0.1, 0.2, 0.3, 0.4, 0.6, 0.7, 0.8]
    a = _signals(tac, [0, 0, 0, 0, 0, 0, 0.5, 0.6, 0.7])
    b = _signals(tac, [0, 0, 0, 0, 0.5, 0.6, 0.7, 0.8, 0.9])
    cal = calibrate([(a, 0.2, 0.6), (b, 0.2, 0.4)])
    assert cal.deform_signal == "camera"
    assert cal.grasp_level == pytest.approx(0.05)
    t_g, t_d, _ = predict(b, cal, 1.0)
    assert (t_g, t_d) == (pytest.approx(0.2), pytest.approx(0.4))
    # now the camera is uninformative (flat) and the tactile level is consistent
    flat = [0.0] * 9
    cal2 = calibrate([(_signals(tac, flat), 0.2, 0.5), (_signals(tac, flat), 0.2, 0.5)])
    assert cal2.deform_signal == "tactile"
    assert cal2.deform_level == pytest.approx(0.35)


def test_reply_is_the_vlm_json_format(template_ds: Path) -> None:
    ds = Dataset(template_ds)
    reply = HeuristicBackend().generate(_request(ds, "rice_ball", "trial_2", ["trial_0"]))
    obj = json.loads(reply.text)
    assert set(obj) == {"reasoning", "t_grasp", "t_deform"}
    assert reply.model == "frames-v1" and reply.finish_reason == "STOP"

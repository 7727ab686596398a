from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from graspstate.data.store import Dataset
from graspstate.features import labels_from_times, step_times, trial_states
from graspstate.supervisor.backends.heuristic import (
    DEFAULT_DEFORM_PRESSURE,
    DEFAULT_GRASP_CONTACT,
    TOLERANCE_S,
    FrameSignals,
    HeuristicBackend,
    calibrate,
    crossing_time,
    first_crossing,
    predict,
    reference_threshold,
    signals_from_taxels,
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
def test_two_references_get_the_human_steps_nearly_right(template_ds: Path, obj: str) -> None:
    """In these hand-made trials the deformation is visual only; the camera cue finds it."""
    ds = Dataset(template_ds)
    backend = HeuristicBackend()
    for target in ("trial_2", "trial_3"):
        trial = ds.load(obj, target)
        lab = parse_label(backend.generate(_request(ds, obj, target, ["trial_0", "trial_1"])).text,
                          trial.duration_s)
        pred = labels_from_times(step_times(trial), lab.t_grasp_s, lab.t_deform_s)
        truth = trial_states(trial, trial.human_annotation)
        assert np.array_equal(pred, truth)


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


def _signals(contact: list[float], pressure: list[float],
             camera: list[float] | None = None) -> FrameSignals:
    """Frames every 0.1 s; camera frames whose change since frame g is |a_i - a_g|."""
    t = np.arange(len(contact)) * 0.1
    gray = None if camera is None else np.asarray(camera, float)[:, None, None] * np.ones(
        (1, 2, 2))
    return FrameSignals(t, np.asarray(contact, dtype=float), np.asarray(pressure, dtype=float),
                        gray)


def test_first_crossing() -> None:
    s = np.array([0.0, 0.0, 0.2, 0.4, 0.6])
    assert first_crossing(s, 0.3) == 3
    assert first_crossing(s, 0.3, start=4) == 4
    assert first_crossing(s, 0.9) is None


def test_signals_from_taxels_contact_is_the_less_covered_pad() -> None:
    z = np.zeros((5, 2, 16))
    z[2:, 0, :8] = 0.3          # left pad half covered from frame 2
    z[3:, 1, :] = 0.6           # right pad fully covered from frame 3
    sig = signals_from_taxels(np.arange(5) * 0.1, z)
    assert np.allclose(sig.contact, [0, 0, 0, 0.5, 0.5])   # min over pads, median of 3
    assert np.allclose(sig.pressure, [0, 0, 0.15, 0.6, 0.6])
    assert sig.cues() == ("pressure",)                      # no camera, no camera cue


def test_reference_threshold_is_mid_way_between_before_and_the_tolerance_window() -> None:
    t = np.arange(12) * 0.1
    s = np.array([0, 0.1, 0.3, 0.2, 0.25, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.0])
    # event at 0.5 s: max before = 0.3 (a bump at 0.2 s), max in [0.5, 0.9] s = 0.9
    assert reference_threshold(s, t, 0.5) == pytest.approx((0.3 + 0.9) / 2)
    # searched from frame 3 on, the bump is not "before"
    assert reference_threshold(s, t, 0.5, start=3) == pytest.approx((0.25 + 0.9) / 2)
    # nothing before the event: the window's maximum
    assert reference_threshold(s, t, 0.0) == pytest.approx(0.3)
    # the threshold reproduces the event on the reference within the tolerance
    th = reference_threshold(s, t, 0.5)
    assert 0.5 <= crossing_time(s, t, th) <= 0.5 + TOLERANCE_S


def test_calibration_without_references_uses_the_documented_defaults() -> None:
    cal = calibrate([])
    assert cal.grasp == (DEFAULT_GRASP_CONTACT,)
    assert cal.deform == ({"pressure": DEFAULT_DEFORM_PRESSURE},)


def test_prediction_averages_references_and_uses_the_camera_cue() -> None:
    contact = [0, 0, 0.5, 1, 1, 1, 1, 1, 1, 1]
    pressure = [0, 0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8]
    camera = [0, 0, 0, 0, 0, 0, 0, 0.5, 0.6, 0.7]          # the outline changes at 0.7 s
    ref = _signals(contact, pressure, camera)
    cal = calibrate([(ref, 0.3, 0.7)])
    # pressure threshold (max 0.5 before 0.7 s, max 0.8 up to 1.1 s) = 0.65; camera
    # threshold (0 before, 0.7 after) = 0.35; the 95th percentile of a uniform change is it
    assert cal.deform[0] == {"pressure": pytest.approx(0.65), "camera": pytest.approx(0.35)}
    t_g, t_d, reason = predict(ref, cal, 1.0)
    assert (t_g, t_d) == (pytest.approx(0.3), pytest.approx(0.7))   # reproduces itself
    assert "camera cue" in reason and "1 references" in reason
    # a target whose pressure rises early but whose outline changes at 0.8 s: the camera
    # decides; a second reference with its change at 0.6 s moves the estimate to the mean
    target = _signals(contact, [0, 0, 0.1, 0.2, 0.3, 0.7, 0.8, 0.9, 0.9, 0.9],
                      [0, 0, 0, 0, 0, 0, 0, 0, 0.5, 0.6])
    assert predict(target, cal, 1.0)[1] == pytest.approx(0.8)
    ref2 = _signals(contact, pressure, [0, 0, 0, 0, 0, 0, 0.2, 0.3, 0.3, 0.3])
    cal2 = calibrate([(ref, 0.3, 0.7), (ref2, 0.3, 0.6)])
    assert cal2.deform[1]["camera"] == pytest.approx(0.15)
    assert predict(target, cal2, 1.0)[1] == pytest.approx(0.8)     # both cross at 0.8 s
    # without a camera on the target, the pressure thresholds stand in
    blind = _signals(contact, [0, 0, 0.1, 0.2, 0.3, 0.7, 0.8, 0.9, 0.9, 0.9])
    assert predict(blind, cal, 1.0)[1] == pytest.approx(0.5)
    # the deformation search starts at the grasp frame, not before
    late = _signals([0, 0, 0, 0, 1, 1, 1, 1], [0.9, 0.1, 0.2, 0.3, 0.5, 0.6, 0.7, 0.8])
    assert predict(late, calibrate([]), 1.0)[:2] == (pytest.approx(0.4), pytest.approx(0.4))


def test_reply_is_the_vlm_json_format(template_ds: Path) -> None:
    ds = Dataset(template_ds)
    reply = HeuristicBackend().generate(_request(ds, "rice_ball", "trial_2", ["trial_0"]))
    obj = json.loads(reply.text)
    assert set(obj) == {"reasoning", "t_grasp", "t_deform"}
    assert reply.model == "frames-v4" and reply.finish_reason == "STOP"

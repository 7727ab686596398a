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
    FrameSignals,
    HeuristicBackend,
    calibrate,
    crossing_level,
    first_crossing,
    fit_threshold,
    predict,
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


def _signals(contact: list[float], pressure: list[float],
             camera: list[float] | None = None) -> FrameSignals:
    """Frames every 0.1 s; camera frames whose change since frame g is |a_i - a_g|."""
    t = np.arange(len(contact)) * 0.1
    gray = None if camera is None else np.asarray(camera, float)[:, None, None] * np.ones(
        (1, 2, 2))
    return FrameSignals(t, np.asarray(contact, dtype=float), np.asarray(pressure, dtype=float),
                        gray)


def test_crossing_level_and_first_crossing() -> None:
    s = np.array([0.0, 0.0, 0.2, 0.4, 0.6])
    assert crossing_level(s, 2) == pytest.approx(0.1)
    assert crossing_level(s, 0) == 0.0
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


def test_calibration_without_references_uses_the_documented_defaults() -> None:
    cal = calibrate([])
    assert (cal.grasp_contact, cal.deform_signal, cal.deform_level) == (
        DEFAULT_GRASP_CONTACT, "pressure", DEFAULT_DEFORM_PRESSURE)


def test_one_reference_gives_its_own_levels_and_reproduces_itself() -> None:
    ref = _signals([0, 0, 0.5, 1, 1, 1, 1, 1], [0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
    cal = calibrate([(ref, 0.3, 0.5)])
    assert cal.grasp_contact == pytest.approx(0.75)
    assert (cal.deform_signal, cal.deform_level) == ("pressure", pytest.approx(0.45))
    t_g, t_d, _ = predict(ref, cal, 1.0)
    assert (t_g, t_d) == (pytest.approx(0.3), pytest.approx(0.5))


def test_threshold_minimises_the_references_time_error() -> None:
    # the references' own onset levels are 0.45 and 0.55: 0.45 puts b's onset 0.1 s early,
    # 0.55 puts a's 0.1 s late; their median 0.5 is right for both
    a = np.array([0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])     # onset 0.5 s
    b = np.array([0, 0.1, 0.2, 0.3, 0.4, 0.45, 0.65, 0.7])   # onset 0.6 s
    t = np.arange(8) * 0.1
    assert fit_threshold([(a, t, 0.5, 0), (b, t, 0.6, 0)]) == pytest.approx(0.5)
    # a third reference like a: levels 0.45, 0.55, 0.45 (median 0.45); 0.45 misses only b
    # (by 0.1 s), 0.55 misses a and c
    c = np.array([0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7])
    assert fit_threshold([(a, t, 0.5, 0), (b, t, 0.6, 0), (c, t, 0.5, 0)]) == pytest.approx(
        0.45)
    # the deformation search starts at the grasp frame, not before
    d = _signals([0, 0, 0, 0, 1, 1, 1, 1], [0.9, 0.1, 0.2, 0.3, 0.5, 0.6, 0.7, 0.8])
    t_g, t_d, _ = predict(d, calibrate([]), 1.0)
    assert (t_g, t_d) == (pytest.approx(0.4), pytest.approx(0.4))


def test_leave_one_out_picks_the_deformation_signal_that_agrees() -> None:
    contact = [0, 0, 1, 1, 1, 1, 1, 1, 1]
    pressure = [0, 0, 0.1, 0.2, 0.3, 0.4, 0.6, 0.7, 0.8]
    # onset at 0.6 s and 0.4 s: the camera jumps by 0.5 at the onset in both, the pressure
    # level at the onset differs (0.6 vs 0.3)
    a = _signals(contact, pressure, [0, 0, 0, 0, 0, 0, 0.5, 0.6, 0.7])
    b = _signals(contact, pressure, [0, 0, 0, 0, 0.5, 0.6, 0.7, 0.8, 0.9])
    cal = calibrate([(a, 0.2, 0.6), (b, 0.2, 0.4)])
    assert cal.deform_signal == "camera"
    assert predict(b, cal, 1.0)[:2] == (pytest.approx(0.2), pytest.approx(0.4))
    # a flat camera and consistent pressure: the pressure wins
    flat = [0.0] * 9
    cal2 = calibrate([(_signals(contact, pressure, flat), 0.2, 0.5),
                      (_signals(contact, pressure, flat), 0.2, 0.5)])
    assert (cal2.deform_signal, cal2.deform_level) == ("pressure", pytest.approx(0.35))


def test_reply_is_the_vlm_json_format(template_ds: Path) -> None:
    ds = Dataset(template_ds)
    reply = HeuristicBackend().generate(_request(ds, "rice_ball", "trial_2", ["trial_0"]))
    obj = json.loads(reply.text)
    assert set(obj) == {"reasoning", "t_grasp", "t_deform"}
    assert reply.model == "frames-v2" and reply.finish_reason == "STOP"

"""The stability report from stored closed-loop trials, checked against scikit-learn."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy import stats
from sklearn.metrics import accuracy_score, f1_score, jaccard_score

from graspstate.control.force_adjuster import ForceAdjuster
from graspstate.data.store import Dataset
from graspstate.evaluation.stability import PAPER_TABLE, closed_loop_pairs, stability_report
from graspstate.features import step_times

from .fakes import ManualClock, SpringObject, ThresholdPredictor, force_scaler, with_ground_truth


def _closed_loop(obj_name: str, seed: int, deform_N: float, gt_grasp_step: int,
                 gt_deform_step: int, success: bool):
    obj = SpringObject(seed=seed)
    pred = ThresholdPredictor((0.35 - 0.1) / 1.3, (deform_N - 0.1) / 1.3, force_scaler())
    res = ForceAdjuster(samples_per_step=3, step_duration_s=0.3).run(
        pred, obj_name, obj, obj, clock=ManualClock(), trial_id=f"cl-{seed}")
    trial = res.trial
    return with_ground_truth(trial, seed, gt_grasp_step, gt_deform_step, success)


def test_report_matches_sklearn_on_the_one_step_ahead_pairs(tmp_path: Path) -> None:
    trials = [_closed_loop("rice_ball", 1, 0.85, 3, 8, True),
              _closed_loop("rice_ball", 2, 0.75, 2, 9, True),
              _closed_loop("paper_cup", 3, 0.95, 3, 6, False)]
    ds = Dataset.create(tmp_path / "runs")
    ds.add_trials(trials)
    stored = list(ds.trials())
    report = stability_report(stored, figure=tmp_path / "fig.png")
    assert (tmp_path / "fig.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    rows = {r["trial_id"]: r for r in report["trials"]}
    # by hand: trial cl-1 stops at 0.8 N (step 7); GT appropriate = steps 3..7
    assert rows["cl-1"]["chosen_force_N"] == pytest.approx(0.8)
    assert rows["cl-1"]["in_appropriate_interval"] is True
    assert rows["cl-1"]["gt_appropriate_N"] == pytest.approx([0.4, 0.8])
    # cl-3: held 0.9 N but GT deformation starts at step 6 (0.7 N): outside the interval
    assert rows["cl-3"]["in_appropriate_interval"] is False
    truth, pred = [], []
    for trial in stored:
        r = rows[trial.trial_id]
        t, p = closed_loop_pairs(np.array(r["predicted_next"]), np.array(r["gt_states"]))
        assert t.size == len(r["gt_states"]) - 1
        truth.append(t)
        pred.append(p)
    t_all, p_all = np.concatenate(truth), np.concatenate(pred)
    assert report["overall"]["accuracy"] == pytest.approx(accuracy_score(t_all, p_all))
    assert report["overall"]["f1"] == pytest.approx(f1_score(t_all, p_all, average="macro"))
    rice = [i for i, trial in enumerate(stored) if trial.object == "rice_ball"]
    assert len(rice) == 2
    rice_t = np.concatenate([truth[i] for i in rice])
    rice_p = np.concatenate([pred[i] for i in rice])
    assert report["per_object"]["rice_ball"]["accuracy"] == pytest.approx(
        accuracy_score(rice_t, rice_p))
    assert report["per_object"]["rice_ball"]["paper"] == PAPER_TABLE["rice_ball"]
    # the paper's overall row covers its three objects, not this rice ball + paper cup set
    assert report["overall"]["paper"] is None
    full = stability_report([*stored, _closed_loop("sandwich", 4, 0.85, 3, 8, True)])
    assert full["overall"]["paper"] == PAPER_TABLE["overall"]
    assert report["overall"]["transport_success"] == 2
    assert report["overall"]["in_appropriate_interval"] == 2
    # success = in the interval *and* carried: cl-1 and cl-2 (cl-3 is neither)
    assert report["overall"]["held_and_carried"] == 2
    ci = stats.binomtest(2, 3).proportion_ci(confidence_level=0.95, method="wilson")
    assert report["overall"]["held_and_carried_ci95"] == pytest.approx([ci.low, ci.high])
    assert report["per_object"]["paper_cup"]["held_and_carried"] == 0


def test_pairs_by_hand_with_and_without_the_replayed_next_step() -> None:
    pred = np.array([0, 1, 1, 2])   # made at steps 0..3, for steps 1..4
    gt = np.array([0, 0, 1, 1])     # executed steps 0..3
    t, p = closed_loop_pairs(pred, gt)
    assert t.tolist() == [0, 1, 1] and p.tolist() == [0, 1, 1]
    t, p = closed_loop_pairs(pred, gt, next_state=1)  # step 4 would still be appropriate
    assert t.tolist() == [0, 1, 1, 1] and p.tolist() == [0, 1, 1, 2]


def test_a_run_that_is_not_closed_loop_is_refused(make_trial) -> None:
    with pytest.raises(ValueError, match="not a closed-loop"):
        stability_report([make_trial()])


def test_a_run_without_simulator_truth_is_scored_against_its_human_annotation() -> None:
    # a real-robot run (``control --robot hsr``) records no physics: its ground truth is the
    # human annotation of its video, as in the paper; it used to be scored against "sliding
    # on every step" (times of None read as never reached)
    from graspstate.data.trial import Annotation
    from graspstate.errors import InputError
    from graspstate.features import trial_states

    trial = _closed_loop("rice_ball", 5, 0.85, 3, 8, True)
    del trial.extra["ground_truth"], trial.extra["transport"]
    with pytest.raises(InputError, match="no ground truth") as err:
        stability_report([trial])
    assert "rice_ball/cl-5" in str(err.value) and "graspstate annotate" in str(err.value)
    times = step_times(trial)
    trial.annotations = [Annotation(t_grasp_s=float(times[2] - 0.05),
                                    t_deform_s=float(times[-1] + 1.0), source="human",
                                    author="me")]
    report = stability_report([trial])
    row = report["trials"][0]
    assert row["ground_truth_source"] == "human annotation"
    assert row["gt_states"] == trial_states(trial).tolist() == [0, 0] + [1] * 6
    assert row["in_appropriate_interval"] is True
    t, p = np.array(row["gt_states"][1:]), np.array(row["predicted_next"][:-1])
    assert report["overall"]["accuracy"] == pytest.approx(accuracy_score(t, p))
    assert report["overall"]["f1"] == pytest.approx(f1_score(t, p, average="macro"))
    assert report["overall"]["iou_appropriate"] == pytest.approx(jaccard_score(t == 1, p == 1))


def test_the_reported_appropriate_interval_does_not_stop_at_the_held_step() -> None:
    # the run holds 0.8 N (step 7); the ground truth stays appropriate up to 0.9 N (the
    # replayed step 8). The row said "GT appropriate 0.4–0.8", as if the hold were at the top
    trial = _closed_loop("rice_ball", 6, 0.85, 3, 9, True)
    trial.extra["ground_truth"]["next_step_state"] = 1
    row = stability_report([trial])["trials"][0]
    assert row["chosen_force_N"] == pytest.approx(0.8)
    assert row["gt_appropriate_N"] == pytest.approx([0.4, 0.9])
    assert row["gt_appropriate_top_known"] is False   # 1.0 N was never seen
    trial.extra["ground_truth"]["next_step_state"] = 2
    row = stability_report([trial])["trials"][0]
    assert row["gt_appropriate_N"] == pytest.approx([0.4, 0.8])
    assert row["gt_appropriate_top_known"] is True
    # a stored run without the replay: the top is open when the last step was appropriate
    del trial.extra["ground_truth"]["next_step_state"]
    row = stability_report([trial])["trials"][0]
    assert row["gt_appropriate_N"] == pytest.approx([0.4, 0.8])
    assert row["gt_appropriate_top_known"] is False


def test_the_trial_table_shows_an_open_interval_and_an_unrecorded_transport() -> None:
    import io

    from rich.console import Console

    from graspstate.cli.commands_control import _render

    trial = _closed_loop("rice_ball", 6, 0.85, 3, 9, True)
    trial.extra["ground_truth"]["next_step_state"] = 1
    del trial.extra["transport"]           # as a real-robot run: the carry is not recorded
    buf = io.StringIO()
    _render(Console(file=buf, width=300), stability_report([trial]))
    line = next(x for x in buf.getvalue().splitlines() if "cl-6" in x)
    assert "0.4–≥0.9" in line
    assert "not recorded" in line and "failed" not in line


def test_runs_without_a_transport_record_are_not_counted_as_failed_carries(capsys) -> None:
    """A real robot's runs carry nothing (the motion is the user's code): they used to count
    as transport failures, so a perfect set of holds read "held and carried 0 of 2"."""
    import io

    from rich.console import Console

    from graspstate.cli.app import held_and_carried_line
    from graspstate.cli.commands_control import _render
    from graspstate.data.trial import Annotation

    real = []
    for seed in (5, 6):
        trial = _closed_loop("rice_ball", seed, 0.85, 3, 8, True)
        del trial.extra["ground_truth"], trial.extra["transport"]
        times = step_times(trial)
        trial.annotations = [Annotation(t_grasp_s=float(times[2] - 0.05),
                                        t_deform_s=float(times[-1] + 1.0), source="human",
                                        author="me")]
        real.append(trial)
    report = stability_report(real)
    overall = report["overall"]
    assert (overall["in_appropriate_interval"], overall["transport_recorded"]) == (2, 0)
    assert overall["held_and_carried"] is None and overall["held_and_carried_ci95"] is None
    assert held_and_carried_line(overall) == (
        "held in the appropriate interval: 2 of 2; carried: no transport recorded (on a real "
        "robot the motion is your code)")
    buf = io.StringIO()
    _render(Console(file=buf, width=400), report)
    row = next(line for line in buf.getvalue().splitlines() if "all objects" in line)
    assert "not recorded" in row and "0/2" not in row
    # one simulated run (carried) beside them: only it counts toward held and carried
    sim = _closed_loop("rice_ball", 7, 0.85, 3, 8, True)
    mixed = stability_report([*real, sim])["overall"]
    assert (mixed["held_and_carried_of"], mixed["transport_recorded"]) == (1, 1)
    assert held_and_carried_line(mixed).endswith("; 2 run(s) without a transport record left out")

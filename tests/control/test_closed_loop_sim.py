"""The closed loop on the simulated robot: records, physics ground truth, faults, the CLI."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from graspstate.cli import main
from graspstate.control.force_adjuster import FAULT_REASONS, ForceAdjuster
from graspstate.data.camera import read_frame_times
from graspstate.data.store import Dataset
from graspstate.evaluation.stability import (
    fit_predictor,
    fresh_seeds,
    run_closed_loop_sim,
    sim_adjuster,
    stability_report,
    used_seeds,
)
from graspstate.features import (
    first_contact_finger,
    labels_from_times,
    raw_step_features,
    step_times,
)
from graspstate.sim import SimRobot, simulate_dataset

from .test_force_adjuster import DropoutSensor, NaNSensor, StuckForceGripper

OBJ = "paper_cup"


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory):
    root = tmp_path_factory.mktemp("sim") / "ds"
    ds = simulate_dataset(root, objects=(OBJ,), n_trials=3, seed=0, render=False)
    return ds, fit_predictor(ds, [OBJ])


class RecordingGripper:
    """Passes commands to the sim and keeps every one (to check the maximum)."""

    def __init__(self, inner) -> None:
        self.inner, self.commands = inner, []

    def apply_force(self, newtons: float) -> None:
        self.commands.append(float(newtons))
        self.inner.apply_force(newtons)

    def read_force(self) -> float:
        return self.inner.read_force()


def test_closed_loop_trial_carries_physics_truth_and_its_own_record(trained) -> None:
    ds, model = trained
    seed = fresh_seeds(0, OBJ, 1, used_seeds(ds))[0]
    assert seed not in used_seeds(ds)
    trial = run_closed_loop_sim(model, OBJ, seed, trial_id="cl-test")
    control, gt = trial.extra["control"], trial.extra["ground_truth"]
    assert control["max_commanded_N"] <= 1.4 + 1e-12
    assert len(control["steps"]) == trial.n_steps
    # the ground truth is the simulator's, replayed independently from the same seed
    replay = SimRobot(OBJ, seed=seed)
    for step in control["commands_N"]:
        replay.apply_force(step)
        replay.sleep(1.0)
    # same physics; the closed loop sleeps in 25 ms pieces, so times agree to one 10 ms tick
    assert gt["t_grasp_s"] == pytest.approx(replay.ground_truth()["t_grasp_s"], abs=0.011)
    states = labels_from_times(step_times(trial), gt["t_grasp_s"] or math.inf,
                               gt["t_deform_s"] or math.inf)
    assert gt["states"] == states.tolist()
    # online u_k are exactly the offline features of the recorded trial
    online = np.array([s["u"] for s in control["steps"]])
    offline = model.scaler(OBJ).transform(raw_step_features(trial))
    np.testing.assert_allclose(online, offline, atol=1e-12)
    # and the online predictions are the predictor's batch predictions on the recorded trial
    batch = model.predict(trial, OBJ)
    assert [s["predicted_next"] for s in control["steps"]] == [int(v) for v in batch]
    # the counterfactual next step: a replay with the closed loop's own sleeps reproduces its
    # physics exactly, and the state it gives is the label of the step after the last one
    nxt = gt["next_step"]
    assert gt["t_grasp_s"] is not None and gt["t_grasp_s"] <= trial.duration_s
    assert nxt["replay_t_grasp_s"] == pytest.approx(gt["t_grasp_s"], abs=1e-9)
    assert control["stop_reason"] == "excessive_next"
    assert gt["next_step_state"] in (0, 1, 2)
    assert nxt["force_N"] == pytest.approx(control["chosen_force_N"] + 0.1)
    transport = trial.extra["transport"]
    assert transport["attempted"] is True and "slipped" in transport
    assert transport["held_force_N"] > 0


def test_fault_injection_on_the_simulated_robot(trained) -> None:
    _, model = trained
    adjuster = sim_adjuster()
    cases = {
        "dropout": lambda r: (r.gripper, DropoutSensor(r.tactile, 130, TimeoutError("gone"))),
        "nan": lambda r: (r.gripper, NaNSensor(r.tactile, 90, RuntimeError())),
        "stuck": lambda r: (StuckForceGripper(r.gripper, 100), r.tactile),
    }
    for name, make in cases.items():
        robot = SimRobot(OBJ, seed=12345)
        gripper, tactile = make(robot)
        rec = RecordingGripper(gripper)
        res = adjuster.run(model, OBJ, rec, tactile, clock=robot.clock, trial_id=name)
        assert res.stop_reason in FAULT_REASONS, name
        assert max(rec.commands) <= 1.4 + 1e-12
        assert robot.commanded_force_N == rec.commands[-1]  # held, not raised after the fault
        assert all(b > a for a, b in zip(rec.commands, rec.commands[1:], strict=False))


def test_a_fault_mid_step_scores_the_last_prediction_against_that_step(trained, monkeypatch
                                                                       ) -> None:
    # the sensor drops out during step 6: step 6 was commanded but gave no prediction, so
    # the last prediction (made at step 5) is for step 6, not for the step after it
    from graspstate.evaluation import stability

    sps = sim_adjuster().samples_per_step

    class UnpluggedDuringStep6(SimRobot):
        def __init__(self, *args, **kwargs) -> None:
            super().__init__(*args, **kwargs)
            self.tactile = DropoutSensor(self.tactile, sps * 6 + 5, ConnectionError("gone"))

    monkeypatch.setattr(stability, "SimRobot", UnpluggedDuringStep6)
    _, model = trained
    trial = stability.run_closed_loop_sim(model, OBJ, 12345, trial_id="cl-fault")
    control, gt = trial.extra["control"], trial.extra["ground_truth"]
    assert control["stop_reason"] == "sensor_fault"
    assert len(control["commands_N"]) == 7 and len(control["steps"]) == 6
    assert gt["next_step"]["force_N"] == pytest.approx(control["commands_N"][6])
    entry = stability.trial_entry(trial)
    assert len(entry["_truth"]) == len(entry["_pred"]) == 6
    assert entry["_truth"][:5].tolist() == gt["states"][1:6]
    # the full step 6 in the replay reaches the state the partial step 6 already shows
    assert entry["_truth"][5] == gt["states"][6]


def test_lower_maximum_is_never_exceeded_on_the_sim(trained) -> None:
    _, model = trained
    robot = SimRobot(OBJ, seed=777)
    rec = RecordingGripper(robot.gripper)
    res = ForceAdjuster(max_force_N=0.45, samples_per_step=40).run(
        model, OBJ, rec, robot.tactile, clock=robot.clock)
    assert max(rec.commands) <= 0.45 and res.max_commanded_N <= 0.45
    assert robot.commanded_force_N <= 0.45


def test_camera_is_recorded_on_the_trial_clock(trained) -> None:
    _, model = trained
    trial = run_closed_loop_sim(model, OBJ, 4242, trial_id="cam",
                                adjuster=sim_adjuster(record_camera=True))
    assert trial.camera_path is not None
    times = read_frame_times(trial.camera_path)
    assert times.size >= 10 * trial.n_steps  # ~15 fps over 1 s steps
    assert times[0] >= 0 and times[-1] <= trial.duration_s + 0.1


def test_cli_control_then_report_from_stored_runs(trained, tmp_path: Path, capsys) -> None:
    ds, _ = trained
    runs = tmp_path / "runs"
    code = main(["control", "--sim", "--object", OBJ, "--trials", "2", "--dataset",
                 str(ds.root), "--runs", str(runs), "--seed", "3", "--json"])
    assert code == 0
    live = json.loads(capsys.readouterr().out)
    assert len(live["trials"]) == 2
    for row in live["trials"]:
        for key, kind in (("object", str), ("chosen_force_N", float), ("max_commanded_N", float),
                          ("in_appropriate_interval", bool), ("transport_success", bool)):
            assert isinstance(row[key], kind)
        assert row["max_commanded_N"] <= 1.4
    assert set(live["overall"]) >= {"accuracy", "f1", "iou_appropriate"}
    stored = Dataset(runs)
    assert len(stored.trial_ids(OBJ)) == 2
    assert stability_report(list(stored.trials()))["overall"] == live["overall"]
    # which fingertip touched first, from the stored run; compared with the training trials
    counts = fit_predictor(ds, [OBJ]).training_first_contact(OBJ)
    for row in live["trials"]:
        finger = first_contact_finger(raw_step_features(stored.load(OBJ, row["trial_id"])))
        assert row["first_contact_finger"] == finger
        assert row["first_contact_in_training"] is (None if finger is None
                                                    else counts[finger] > 0)
        assert row["training_mirrored"] is True  # the default training
    code = main(["evaluate", "stability", str(ds.root), "--from-runs", "--runs", str(runs),
                 "--json"])
    assert code == 0
    again = json.loads(capsys.readouterr().out)
    assert again["overall"] == live["overall"]
    k = sum(r["in_appropriate_interval"] and r["transport_success"] for r in live["trials"])
    assert live["overall"]["held_and_carried"] == k
    # the text report: untruncated headers in a pipe, and the success count with its interval
    assert main(["evaluate", "stability", str(ds.root), "--from-runs", "--runs",
                 str(runs)]) == 0
    text = capsys.readouterr().out
    assert "transport ok" in text and "GT appropriate N" in text
    lo, hi = live["overall"]["held_and_carried_ci95"]
    assert (f"held in the appropriate interval and carried: {k} of 2 (Wilson 95 % interval "
            f"of the rate {lo:.2f}–{hi:.2f})") in text
    # the same command again picks new fresh seeds instead of colliding
    assert main(["control", "--sim", "--object", OBJ, "--trials", "1", "--dataset",
                 str(ds.root), "--runs", str(runs), "--seed", "3", "--json"]) == 0
    capsys.readouterr()
    assert len(Dataset(runs).trial_ids(OBJ)) == 3
    assert len(used_seeds(Dataset(runs))) == 3


def test_cli_errors_name_the_problem(trained, tmp_path: Path, capsys) -> None:
    ds, _ = trained
    assert main(["control", "--sim", "--object", "teapot", "--dataset", str(ds.root)]) == 2
    assert "teapot" in capsys.readouterr().err
    assert main(["control", "--sim", "--object", OBJ, "--runs", str(tmp_path / "r")]) == 2
    assert "--model" in capsys.readouterr().err
    assert main(["control", "--sim", "--object", "sandwich", "--dataset", str(ds.root),
                 "--runs", str(tmp_path / "r2")]) == 2
    assert "sandwich" in capsys.readouterr().err


def test_no_lift_when_no_level_was_predicted_appropriate(trained) -> None:
    """A predictor that jumps from sliding to excessive (no appropriate level between): the
    runner records the ramp but does not carry an object it believes is not held."""
    from graspstate.features import FeatureScaler

    from .fakes import ThresholdPredictor

    ds, _ = trained
    scaler = FeatureScaler().fit([raw_step_features(t) for t in ds.trials(OBJ)])
    jump = (0.35 - scaler.low_[2]) / (scaler.high_[2] - scaler.low_[2])
    trial = run_closed_loop_sim(ThresholdPredictor(jump, jump, scaler), OBJ, seed=4242,
                                trial_id="jump")
    control, transport = trial.extra["control"], trial.extra["transport"]
    assert control["stop_reason"] == "excessive_before_appropriate"
    assert [s["predicted_next"] for s in control["steps"]][-1] == 2
    assert 1 not in [s["predicted_next"] for s in control["steps"]]
    assert transport["attempted"] is False and transport["success"] is False


def _row(trial_id: str, held: bool, finger: str | None, seen: bool | None,
         mirrored: bool = False) -> dict:
    return {"object": OBJ, "trial_id": trial_id, "chosen_force_N": 0.5,
            "gt_appropriate_N": [0.3, 0.8], "transport": {}, "transport_success": held,
            "in_appropriate_interval": held, "stop_reason": "excessive_next",
            "first_contact_finger": finger, "first_contact_in_training": seen,
            "training_mirrored": mirrored}


def test_report_text_points_at_an_unseen_first_finger_only_when_the_trial_failed() -> None:
    import io

    from rich.console import Console

    from graspstate.cli.commands_control import _render

    score = {"accuracy": 1.0, "f1": 1.0, "iou_appropriate": 1.0, "trials": 4,
             "in_appropriate_interval": 2, "transport_success": 2, "held_and_carried": 1,
             "held_and_carried_ci95": [0.05, 0.7], "paper": {}}
    report = {"trials": [_row("a", False, "left", False), _row("b", True, "left", False),
                         _row("c", False, "right", True), _row("d", False, None, None),
                         _row("e", False, "both", False), _row("f", False, "both", False, True)],
              "per_object": {OBJ: score}, "overall": score}
    buf = io.StringIO()
    _render(Console(file=buf, width=400), report)
    hints = [line for line in buf.getvalue().splitlines() if "extrapolated" in line]
    assert len(hints) == 3
    assert hints[0].startswith(f"{OBJ} a: the left fingertip touched first, which no")
    assert hints[1].startswith(f"{OBJ} e: both fingertips touched at once, which no")
    assert all("mirror_fingers" in h for h in hints[:2])
    # already trained with mirrored fingers: only another training trial can cover it
    assert "mirror_fingers" not in hints[2] and "placed that way covers it" in hints[2]


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    assert err.startswith("error: ") and err.count("\n") == 1, err
    return err


@pytest.mark.parametrize("command", ["control", "stability"])
@pytest.mark.parametrize("max_force", ["inf", "nan", "0", "-1", "0.05"])
def test_max_force_must_be_finite_positive_and_reach_a_step(trained, tmp_path: Path, capsys,
                                                           command, max_force) -> None:
    ds, _ = trained
    runs = tmp_path / "R"
    argv = (["control", "--sim", "--object", OBJ, "--dataset", str(ds.root)]
            if command == "control" else ["evaluate", "stability", str(ds.root), "--objects", OBJ])
    assert main([*argv, "--runs", str(runs), "--trials", "1", "--max-force", max_force]) == 2
    assert "--max-force=" in _one_error_line(capsys)
    assert not runs.exists()


def test_failed_closed_loop_commands_leave_no_runs_dataset(trained, tmp_path: Path, capsys,
                                                           monkeypatch) -> None:
    ds, _ = trained
    runs = tmp_path / "R"
    cases = [
        (["evaluate", "stability", str(ds.root), "--objects", OBJ, "--trials", "0"],
         "--trials=0"),
        (["control", "--sim", "--object", OBJ, "--dataset", str(ds.root), "--trials", "0"],
         "--trials=0"),
        (["evaluate", "stability", str(ds.root), "--objects", OBJ, "--model",
          str(tmp_path / "nonexistent")], "nonexistent"),
        (["control", "--sim", "--object", OBJ], "--model"),
        (["control", "--sim", "--object", "teapot", "--dataset", str(ds.root)], "--object="),
        (["evaluate", "stability", str(ds.root), "--objects", f"{OBJ},teapot"], "--objects="),
    ]
    for argv, named in cases:
        assert main([*argv, "--runs", str(runs)]) == 2, argv
        assert named in _one_error_line(capsys), argv
        assert not runs.exists(), argv
    # a failure during the runs removes the RUNS this command created, not an existing one
    from graspstate.evaluation import stability

    def boom(*args, **kwargs):
        raise RuntimeError("simulator crashed")

    monkeypatch.setattr(stability, "run_closed_loop_sim", boom)
    argv = ["control", "--sim", "--object", OBJ, "--dataset", str(ds.root), "--runs",
            str(runs), "--trials", "1"]
    with pytest.raises(RuntimeError):
        main(argv)
    assert not runs.exists()
    Dataset.create(runs)
    with pytest.raises(RuntimeError):
        main(argv)
    assert (runs / "dataset.json").is_file()


def test_evaluate_stability_takes_one_comma_separated_objects_token(trained, tmp_path: Path,
                                                                    capsys) -> None:
    ds, _ = trained
    runs = tmp_path / "R"
    assert main(["control", "--sim", "--objects", f"{OBJ},", "--dataset", str(ds.root),
                 "--runs", str(runs), "--trials", "1", "--json"]) == 0
    capsys.readouterr()
    for objects in (OBJ, f"{OBJ},", f" {OBJ} "):
        # --objects before DATASET: one token, so it does not swallow the positional
        assert main(["evaluate", "stability", "--objects", objects, str(ds.root), "--from-runs",
                     "--runs", str(runs), "--json"]) == 0
        assert len(json.loads(capsys.readouterr().out)["trials"]) == 1
    for objects in (f"{OBJ},sandwich", f"{OBJ} sandwich", f"{OBJ}, sandwich"):
        assert main(["evaluate", "stability", str(ds.root), "--from-runs", "--runs", str(runs),
                     "--objects", objects]) == 2
        assert "--objects='sandwich'" in _one_error_line(capsys)
    with pytest.raises(SystemExit) as exc:  # two tokens: the second is no option's value
        main(["evaluate", "stability", str(ds.root), "--from-runs", "--runs", str(runs),
              "--objects", OBJ, "sandwich"])
    assert exc.value.code == 2
    capsys.readouterr()


def test_saved_closed_loop_trials_survive_a_failure_after_the_save(trained, tmp_path: Path,
                                                                   capsys, monkeypatch) -> None:
    """Ctrl-C (or any error) while the report or figure is made keeps the stored trials."""
    from graspstate.evaluation import stability

    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(stability, "stability_report", interrupted)
    ds, _ = trained
    runs = tmp_path / "R"
    assert main(["control", "--sim", "--object", OBJ, "--dataset", str(ds.root), "--runs",
                 str(runs), "--trials", "2", "-q"]) == 130
    assert len(Dataset(runs).trial_ids(OBJ)) == 2
    capsys.readouterr()


def test_trials_another_process_stored_in_a_new_runs_survive_a_failure(
        trained, tmp_path: Path, capsys, monkeypatch) -> None:
    """RUNS is new, another process records a trial into it, then this command fails."""
    from graspstate.evaluation import stability

    ds, _ = trained
    runs = tmp_path / "R"
    theirs = next(ds.trials(OBJ))

    def other_writer_then_crash(*args, **kwargs):
        Dataset(runs).add_trials([theirs])  # the other process's trial lands
        raise RuntimeError("simulator crashed")

    monkeypatch.setattr(stability, "run_closed_loop_sim", other_writer_then_crash)
    with pytest.raises(RuntimeError):
        main(["control", "--sim", "--object", OBJ, "--dataset", str(ds.root), "--runs",
              str(runs), "--trials", "1", "-q"])
    assert Dataset(runs).trial_ids(OBJ) == [theirs.trial_id]


def test_figure_under_a_file_is_refused_before_anything_runs(trained, tmp_path: Path,
                                                             capsys) -> None:
    ds, _ = trained
    (tmp_path / "notadir").write_text("x")
    runs = tmp_path / "R"
    for argv in (["control", "--sim", "--object", OBJ, "--dataset", str(ds.root)],
                 ["evaluate", "stability", str(ds.root), "--objects", OBJ]):
        assert main([*argv, "--runs", str(runs), "--trials", "1",
                     "--figure", str(tmp_path / "notadir" / "fig.png")]) == 2
        assert "--figure=" in _one_error_line(capsys)
        assert not runs.exists()
    assert main(["control", "--sim", "--object", OBJ, "--dataset", str(ds.root), "--runs",
                 str(runs), "--trials", "1", "--figure", str(tmp_path)]) == 2
    assert "--figure" in _one_error_line(capsys) and not runs.exists()


def test_a_camera_video_that_cannot_be_written_keeps_the_run(trained, monkeypatch) -> None:
    """Writing the MP4 comes after the ramp; a full disk used to raise out of run() and the
    whole record (chosen force, steps, samples) was lost although the gripper held."""
    import graspstate.control.force_adjuster as fa

    def full_disk(*args, **kwargs):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(fa, "write_mp4", full_disk)
    _, model = trained
    robot = SimRobot(OBJ, seed=4243)
    res = sim_adjuster(record_camera=True).run(model, OBJ, robot.gripper, robot.tactile,
                                               camera=robot.camera, clock=robot.clock)
    assert res.trial is not None and res.trial.camera_path is None
    assert res.chosen_force_N is not None and res.steps
    assert "No space left on device" in res.trial.extra["control"]["camera_error"]
    assert res.trial.n_steps == len(res.steps)


def test_cli_control_ramps_the_ladder_the_model_was_trained_on(trained, tmp_path: Path,
                                                                capsys) -> None:
    # a readout trained on 0.2 N steps (relabelled copies of the simulated trials) used to be
    # driven up 0.1 N steps, each prediction being for a step the ramp did not take
    from dataclasses import replace

    from graspstate.predictor.gsp import GraspStatePredictor

    ds, _ = trained
    ladder = tuple(round(0.2 * k, 1) for k in range(1, 15))
    model = GraspStatePredictor(n_units=100).fit(
        OBJ, [replace(t, force_steps_N=ladder) for t in ds.trials(OBJ)])
    model.save(tmp_path / "m")
    runs = tmp_path / "runs"
    base = ["control", "--sim", "--object", OBJ, "--trials", "1", "--model",
            str(tmp_path / "m"), "--runs", str(runs)]
    assert main([*base, "--max-force", "0.15"]) == 2
    err = capsys.readouterr().err
    assert "--max-force=0.15" in err and "'paper_cup'" in err and "no force step" in err
    assert not runs.exists()
    assert main([*base, "--max-force", "2.0", "--json"]) == 0
    (row,) = json.loads(capsys.readouterr().out)["trials"]
    (run,) = Dataset(runs).trials(OBJ)
    assert run.force_steps_N == ladder[:10]
    commands = run.extra["control"]["commands_N"]
    assert commands == pytest.approx(ladder[:len(commands)])
    assert row["max_commanded_N"] <= 2.0


def test_a_default_adjuster_runs_in_the_sim_with_the_training_step_duration(trained) -> None:
    # next_step_truth divided ForceAdjuster().step_duration_s (None since the default follows
    # the training trials) and crashed
    ds, model = trained
    seed = fresh_seeds(0, OBJ, 1, used_seeds(ds))[0]
    trial = run_closed_loop_sim(model, OBJ, seed, trial_id="cl-d",
                                adjuster=ForceAdjuster(samples_per_step=40,
                                                       record_camera=False))
    assert trial.extra["simulator"]["step_duration_s"] == 1.0  # the simulated trials' 1 s
    assert trial.extra["control"]["step_duration_s"] == 1.0
    assert trial.extra["control"]["step_duration_note"] is None
    same = run_closed_loop_sim(model, OBJ, seed, trial_id="cl-e", adjuster=sim_adjuster())
    assert same.extra["ground_truth"]["next_step_state"] == \
        trial.extra["ground_truth"]["next_step_state"]

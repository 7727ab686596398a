"""``graspstate control --robot hsr`` end to end against stand-ins for the robot's services.

The HSR is a fake ``hsrb_interface`` module (records every call); the fingertips are a local
websocket server speaking xela_server's JSON, whose z counts rise with the force the fake
gripper was last commanded. This tests our wiring of adapters, controller and store, not the
robot.
"""

from __future__ import annotations

import json
import sys
import threading
import time
import types
from pathlib import Path

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.server import serve

from graspstate.cli import main
from graspstate.data.store import Dataset
from graspstate.features import first_contact_finger, raw_step_features
from graspstate.predictor.gsp import GraspStatePredictor

from .xela_fake_server import encode_frame, greeting


class FakeHsr:
    def __init__(self) -> None:
        self.calls: list[tuple] = []
        self.force = 0.0

    # gripper item
    def apply_force(self, effort: float, delicate: bool = False, sync: bool = True) -> None:
        self.calls.append((effort, delicate, sync))
        self.force = effort

    # whole_body item
    @property
    def joint_state(self) -> types.SimpleNamespace:
        return types.SimpleNamespace(name=["hand_motor_joint"], effort=[-self.force * 0.07])


@pytest.fixture
def fake_robot(monkeypatch: pytest.MonkeyPatch):
    hsr = FakeHsr()
    module = types.ModuleType("hsrb_interface")

    class Robot:
        def get(self, name: str, item_type: object = None) -> FakeHsr:
            return hsr

    module.Robot = Robot
    monkeypatch.setitem(sys.modules, "hsrb_interface", module)
    stop = threading.Event()

    def handler(ws) -> None:
        try:
            ws.send(greeting())
            seq = 0
            rest = np.full((16, 3), 37400)
            while not stop.is_set():
                seq += 1
                press = rest.copy()
                press[:, 2] += int(max(hsr.force - 0.3, 0.0) * 2500)
                ws.send(encode_frame(seq, {1: press, 2: press + 3}))
                time.sleep(0.004)
        except ConnectionClosed:
            return

    server = serve(handler, "127.0.0.1", 0)
    thread = threading.Thread(target=server.serve_forever, daemon=True)
    thread.start()
    url = f"ws://127.0.0.1:{server.socket.getsockname()[1]}"
    yield hsr, url
    stop.set()
    server.shutdown()
    thread.join(timeout=5)


def test_real_robot_grasp_is_recorded(fake_robot, make_trial, tmp_path: Path, capsys) -> None:
    hsr, url = fake_robot
    model = GraspStatePredictor(n_units=60).fit(
        "rice_ball", [make_trial(seed=s, trial_id=f"t{s}") for s in range(3)])
    model.save(tmp_path / "model")
    runs = tmp_path / "runs"
    code = main(["control", "--robot", "hsr", "--object", "rice_ball", "--model",
                 str(tmp_path / "model"), "--runs", str(runs), "--xela-url", url,
                 "--step-duration", "0.06", "--samples-per-step", "3", "--max-force", "1.0",
                 "--trial-id", "hsr-1", "--json"])
    out = json.loads(capsys.readouterr().out)
    assert code == 0, out
    assert out["recorded"] and not out["faulted"]
    efforts = [c[0] for c in hsr.calls]
    assert max(efforts) <= 1.0 and efforts == sorted(efforts)
    assert all(c[1] == (c[0] < 0.8) and c[2] is False for c in hsr.calls)
    trial = Dataset(runs).load("rice_ball", "hsr-1")
    assert trial.extra["robot"]["kind"] == "hsr"
    assert trial.extra["control"]["commands_N"] == pytest.approx(efforts)
    # the recorded tactile is what the fake server streamed (z rises past 0.3 N)
    assert trial.tactile[0, 0, 0, 2] == 37400
    finger = first_contact_finger(raw_step_features(trial))
    assert out["first_contact_finger"] == finger
    assert out["first_contact_in_training"] is (
        None if finger is None else model.training_first_contact("rice_ball")[finger] > 0)
    assert out["training_mirrored"] is True
    np.testing.assert_allclose(trial.force_N[-1], efforts[-1], atol=1e-9)


def test_real_robot_commands_nothing_when_xela_is_down(fake_robot, make_trial, tmp_path: Path,
                                                      capsys) -> None:
    hsr, _ = fake_robot
    model = GraspStatePredictor(n_units=40).fit("rice_ball", [make_trial(), make_trial(seed=2)])
    model.save(tmp_path / "model")
    code = main(["control", "--robot", "hsr", "--object", "rice_ball", "--model",
                 str(tmp_path / "model"), "--runs", str(tmp_path / "runs"),
                 "--xela-url", "ws://127.0.0.1:9", "--xela-wait", "0.3",
                 "--step-duration", "0.05", "--samples-per-step", "2"])
    err = capsys.readouterr().err
    assert code == 2
    assert "--xela-url='ws://127.0.0.1:9': no tactile stream, nothing was commanded" in err
    assert "not connected to ws://127.0.0.1:9" in err
    assert hsr.calls == []                    # the gripper never moved
    assert not (tmp_path / "runs").exists()   # and no empty RUNS was left


@pytest.mark.parametrize("argv, field", [
    (["--max-force", "inf"], "--max-force=inf"),
    (["--max-force", "0"], "--max-force=0.0"),
    (["--step-duration", "inf"], "--step-duration=inf"),
    (["--step-duration", "0"], "--step-duration=0.0"),
    (["--samples-per-step", "0"], "--samples-per-step=0"),
    (["--xela-wait", "0"], "--xela-wait=0.0"),
])
def test_real_robot_options_are_checked_first(tmp_path: Path, capsys, argv, field) -> None:
    runs = tmp_path / "runs"
    assert main(["control", "--robot", "hsr", "--object", "rice_ball", "--model",
                 str(tmp_path / "model"), "--runs", str(runs), *argv]) == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and field in err and err.count("\n") == 1
    assert not runs.exists()


def test_real_robot_failure_leaves_no_empty_runs(make_trial, tmp_path: Path, capsys,
                                                 monkeypatch: pytest.MonkeyPatch) -> None:
    from graspstate.control.adapters import hsr

    class NoRobot:
        def __init__(self, *args, **kwargs) -> None:
            raise ConnectionError("no robot")

    monkeypatch.setattr(hsr, "HsrGripper", NoRobot)
    GraspStatePredictor(n_units=40).fit("rice_ball", [make_trial(), make_trial(seed=2)]).save(
        tmp_path / "model")
    runs = tmp_path / "runs"
    with pytest.raises(ConnectionError):
        main(["control", "--robot", "hsr", "--object", "rice_ball", "--model",
              str(tmp_path / "model"), "--runs", str(runs)])
    assert not runs.exists()


@pytest.mark.parametrize("when", ["building", "saving"])
def test_ctrl_c_while_the_run_is_recorded_keeps_the_record(fake_robot, make_trial,
                                                           tmp_path: Path, capsys, monkeypatch,
                                                           when) -> None:
    """A Ctrl-C while the finished ramp was turned into a trial, or while that trial was
    written to RUNS, aborted both: the run was lost though the gripper held. It is now held
    until the record is saved; then the command stops as asked (exit 130)."""
    import os
    import signal

    from graspstate.control import force_adjuster

    hsr, url = fake_robot
    model = GraspStatePredictor(n_units=60).fit(
        "rice_ball", [make_trial(seed=s, trial_id=f"t{s}") for s in range(3)])
    model.save(tmp_path / "model")
    if when == "building":
        real = force_adjuster._Run.to_trial

        def to_trial(self, *args, **kwargs):
            os.kill(os.getpid(), signal.SIGINT)
            return real(self, *args, **kwargs)

        monkeypatch.setattr(force_adjuster._Run, "to_trial", to_trial)
    else:
        real_add = Dataset.add_trials

        def add_trials(self, *args, **kwargs):
            os.kill(os.getpid(), signal.SIGINT)
            return real_add(self, *args, **kwargs)

        monkeypatch.setattr(Dataset, "add_trials", add_trials)
    runs = tmp_path / "runs"
    code = main(["control", "--robot", "hsr", "--object", "rice_ball", "--model",
                 str(tmp_path / "model"), "--runs", str(runs), "--xela-url", url,
                 "--step-duration", "0.06", "--samples-per-step", "3", "--max-force", "1.0",
                 "--trial-id", "hsr-1", "--json"])
    captured = capsys.readouterr()
    assert code == 130 and "interrupted (after the run was recorded)" in captured.err
    assert json.loads(captured.out)["recorded"] is True
    trial = Dataset(runs).load("rice_ball", "hsr-1")
    assert trial.extra["control"]["commands_N"] == pytest.approx([c[0] for c in hsr.calls])
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored


def test_real_robot_steps_last_as_long_as_the_training_ones(fake_robot, make_trial,
                                                             tmp_path: Path, capsys) -> None:
    # --step-duration defaulted to 1 s whatever the training ramps held, and a step's
    # settled reading depends on how long it is held
    _, url = fake_robot
    trials = [make_trial(seed=s, trial_id=f"t{s}", dt=0.012) for s in range(3)]  # 0.06 s
    model = GraspStatePredictor(n_units=60).fit("rice_ball", trials)
    assert model.training_step_duration("rice_ball") == pytest.approx(0.06)
    model.save(tmp_path / "model")
    base = ["control", "--robot", "hsr", "--object", "rice_ball", "--model",
            str(tmp_path / "model"), "--runs", str(tmp_path / "runs"), "--xela-url", url,
            "--samples-per-step", "3", "--max-force", "0.6", "--json"]
    assert main([*base, "--trial-id", "a"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["step_duration_s"] == 0.06 and out["training_step_duration_s"] == \
        pytest.approx(0.06) and out["step_duration_note"] is None
    run = Dataset(tmp_path / "runs").load("rice_ball", "a")
    held = np.diff(run.time_s[np.r_[np.flatnonzero(np.diff(run.step)), run.step.size - 1]])
    assert np.median(held) == pytest.approx(0.06, abs=0.02)
    assert main([*base, "--trial-id", "b", "--step-duration", "0.03"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["step_duration_s"] == 0.03
    assert "each step is held 0.03 s, but rice_ball's training steps lasted 0.06 s" in \
        out["step_duration_note"]
    assert main([*base[:-1], "--trial-id", "c", "--step-duration", "0.03"]) == 0
    assert "note: each step is held 0.03 s" in capsys.readouterr().out


def test_a_trial_id_that_cannot_be_recorded_is_refused_before_the_ramp(
        fake_robot, make_trial, tmp_path: Path, capsys, monkeypatch) -> None:
    # the ramp ran (gripper left holding) and the run was then lost at add_trials
    hsr, url = fake_robot
    GraspStatePredictor(n_units=40).fit("rice_ball", [make_trial(), make_trial(seed=2)]).save(
        tmp_path / "model")
    runs = tmp_path / "runs"
    base = ["control", "--robot", "hsr", "--object", "rice_ball", "--model",
            str(tmp_path / "model"), "--runs", str(runs), "--xela-url", url,
            "--step-duration", "0.03", "--samples-per-step", "2", "--max-force", "0.5"]
    assert main([*base, "--trial-id", "run 3"]) == 2
    assert "--trial-id='run 3': must be 1-128 characters" in capsys.readouterr().err
    assert hsr.calls == [] and not runs.exists()
    assert main([*base, "--trial-id", "hsr1", "--json"]) == 0
    capsys.readouterr()
    n_calls = len(hsr.calls)
    assert main([*base, "--trial-id", "hsr1"]) == 2
    err = capsys.readouterr().err
    assert "--trial-id='hsr1': a trial of this id is already in --runs; nothing was " \
           "commanded" in err
    assert len(hsr.calls) == n_calls
    # the default id (the second it started) gets a suffix instead of colliding
    import datetime as dt

    class SameSecond(dt.datetime):
        @classmethod
        def now(cls, tz=None):  # type: ignore[override]
            return dt.datetime(2026, 12, 15, 6, 0, 0, tzinfo=tz)

    monkeypatch.setattr(dt, "datetime", SameSecond)
    ids = []
    for _ in range(3):
        assert main([*base, "--json"]) == 0
        ids.append(json.loads(capsys.readouterr().out)["trial_id"])
    assert ids == ["cl-hsr-20261215T060000", "cl-hsr-20261215T060000-2",
                   "cl-hsr-20261215T060000-3"]
    assert len(Dataset(runs).trial_ids("rice_ball")) == 4

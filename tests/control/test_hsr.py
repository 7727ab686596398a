"""HSR gripper adapter with a fake ``hsrb_interface`` that records calls (adapter logic only)."""

from __future__ import annotations

import signal
import subprocess
import sys
import types
from dataclasses import dataclass, field

import pytest

from graspstate.control.adapters.hsr import HsrGripper, hand_force_from_joint_state
from graspstate.control.faults import ActuatorFault, SensorFault
from graspstate.control.force_adjuster import ForceAdjuster
from graspstate.robot import Gripper

from .fakes import ManualClock, SpringObject, ThresholdPredictor, force_scaler


@dataclass
class FakeJointState:
    name: list[str]
    effort: list[float]


@dataclass
class FakeGripper:
    calls: list[tuple] = field(default_factory=list)
    fail: bool = False

    def apply_force(self, effort: float, delicate: bool = False, sync: bool = True) -> None:
        if self.fail:
            raise RuntimeError("Timed out")
        self.calls.append(("apply_force", effort, delicate, sync))

    def command(self, open_angle: float, motion_time: float = 1.0, sync: bool = True) -> None:
        self.calls.append(("command", open_angle))


@dataclass
class FakeWholeBody:
    joint_state: FakeJointState


@pytest.fixture
def fake_hsrb(monkeypatch: pytest.MonkeyPatch) -> types.SimpleNamespace:
    record = types.SimpleNamespace(robots=0, gets=[], gripper=FakeGripper(),
                                   body=FakeWholeBody(FakeJointState(
                                       ["arm_lift_joint", "hand_motor_joint"], [3.0, -0.035])))

    class Robot:
        def __init__(self) -> None:
            record.robots += 1

        def get(self, name: str, item_type: object = None) -> object:
            record.gets.append(name)
            return {"gripper": record.gripper, "whole_body": record.body}[name]

    module = types.ModuleType("hsrb_interface")
    module.Robot = Robot
    monkeypatch.setitem(sys.modules, "hsrb_interface", module)
    return record


def test_package_imports_without_ros() -> None:
    code = ("import sys, graspstate.control, graspstate.control.adapters.hsr, "
            "graspstate.control.adapters.xela; assert 'hsrb_interface' not in sys.modules; "
            "assert 'rospy' not in sys.modules")
    subprocess.run([sys.executable, "-c", code], check=True)


def test_robot_items_come_from_hsrb_interface(fake_hsrb: types.SimpleNamespace) -> None:
    g = HsrGripper()
    assert isinstance(g, Gripper)
    assert fake_hsrb.robots == 1 and fake_hsrb.gets == ["gripper", "whole_body"]
    g.apply_force(0.3)
    g.apply_force(1.1)
    assert fake_hsrb.gripper.calls == [("apply_force", 0.3, True, False),
                                       ("apply_force", 1.1, False, False)]
    assert g.read_force() == pytest.approx(0.035 / 0.07)


def test_delicate_threshold_and_explicit_mode(fake_hsrb: types.SimpleNamespace) -> None:
    g = HsrGripper(delicate=False, sync=True)
    g.apply_force(0.5)
    assert fake_hsrb.gripper.calls[-1] == ("apply_force", 0.5, False, True)
    g = HsrGripper(delicate=True)
    g.apply_force(0.79)
    g.apply_force(0.8)  # at the threshold HSR has no force control; never ask for it
    assert [c[2] for c in fake_hsrb.gripper.calls[-2:]] == [True, False]


@pytest.mark.parametrize("bad", [1.41, 5.0, -0.1, float("nan"), float("inf")])
def test_never_commands_outside_limits(fake_hsrb: types.SimpleNamespace, bad: float) -> None:
    g = HsrGripper(max_force_N=1.4)
    with pytest.raises(ActuatorFault):
        g.apply_force(bad)
    assert fake_hsrb.gripper.calls == []
    g.apply_force(1.4)
    assert fake_hsrb.gripper.calls[-1][1] == 1.4


def test_sdk_failure_becomes_actuator_fault(fake_hsrb: types.SimpleNamespace) -> None:
    fake_hsrb.gripper.fail = True
    with pytest.raises(ActuatorFault, match="Timed out"):
        HsrGripper().apply_force(0.2)


def test_force_reader_and_joint_state_errors() -> None:
    gripper = FakeGripper()
    g = HsrGripper(gripper, force_reader=lambda: 0.42)
    assert g.read_force() == 0.42
    g = HsrGripper(gripper, force_reader=lambda: float("nan"))
    with pytest.raises(SensorFault):
        g.read_force()
    with pytest.raises(SensorFault, match="hand_motor_joint"):
        hand_force_from_joint_state(FakeJointState(["arm_lift_joint"], [1.0]))
    g.open()
    assert gripper.calls[-1] == ("command", 1.2)


class SwallowsCtrlC(FakeGripper):
    """hsrb_interface's ``sync=True`` path: ``except KeyboardInterrupt: client.cancel_goal()``
    around the wait for the action, then it returns normally. Ctrl-C lands during command
    number ``at``."""

    def __init__(self, obj, at: int) -> None:
        super().__init__()
        self.obj, self.at, self.cancelled = obj, at, []

    def apply_force(self, effort: float, delicate: bool = False, sync: bool = True) -> None:
        self.calls.append(("apply_force", effort, delicate, sync))
        self.obj.apply_force(effort)  # the goal is sent
        if sync:
            try:
                if len(self.calls) == self.at:
                    signal.raise_signal(signal.SIGINT)  # Ctrl-C while waiting for the result
            except KeyboardInterrupt:
                self.cancelled.append(effort)  # client.cancel_goal(); and no re-raise


def test_ctrl_c_swallowed_by_hsrb_interface_in_sync_mode_still_stops_the_ramp() -> None:
    """With sync=True, hsrb_interface catches Ctrl-C while it waits (cancels the goal and
    returns). The adapter used to take that as an acknowledged command, and the ramp went
    on raising the force after the user had pressed Ctrl-C."""
    obj = SpringObject()
    sdk = SwallowsCtrlC(obj, at=3)
    g = HsrGripper(sdk, force_reader=obj.read_force, sync=True)
    pred = ThresholdPredictor(0.0, 6.0, force_scaler())  # would ramp to the top
    res = ForceAdjuster(samples_per_step=4, step_duration_s=0.4).run(
        pred, "sponge", g, obj, clock=ManualClock())
    assert sdk.cancelled == [pytest.approx(0.3)]
    assert res.stop_reason == "interrupted" and res.faulted
    assert [c[1] for c in sdk.calls] == pytest.approx([0.1, 0.2, 0.3])  # nothing after
    assert res.max_commanded_N == pytest.approx(0.3)
    assert res.chosen_force_N == pytest.approx(0.2) and g.commanded_N == pytest.approx(0.2)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # handler restored


def test_sync_mode_without_ctrl_c_is_unchanged() -> None:
    obj = SpringObject()
    sdk = SwallowsCtrlC(obj, at=0)
    g = HsrGripper(sdk, force_reader=obj.read_force, sync=True)
    g.apply_force(0.3)
    assert sdk.calls == [("apply_force", 0.3, True, True)] and g.commanded_N == 0.3
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


class PassesToSpring(FakeGripper):
    def __init__(self, obj) -> None:
        super().__init__()
        self.obj = obj

    def apply_force(self, effort: float, delicate: bool = False, sync: bool = True) -> None:
        super().apply_force(effort, delicate, sync)
        self.obj.apply_force(effort)


def test_a_command_the_adapter_refused_is_not_counted_as_commanded() -> None:
    """The adapter's own maximum (0.5 N) is below the adjuster's (1.4 N): 0.6 N is refused
    before anything reaches the robot, so the record's max_commanded_N is 0.5 N (it said
    0.6 N, a force the gripper never got)."""
    obj = SpringObject()
    sdk = PassesToSpring(obj)
    g = HsrGripper(sdk, force_reader=obj.read_force, max_force_N=0.5)
    pred = ThresholdPredictor(0.0, 6.0, force_scaler())
    res = ForceAdjuster(samples_per_step=4, step_duration_s=0.4).run(
        pred, "sponge", g, obj, clock=ManualClock())
    assert res.stop_reason == "actuator_fault" and "not sent" in res.detail
    assert max(c[1] for c in sdk.calls) == pytest.approx(0.5)
    assert res.max_commanded_N == pytest.approx(0.5)
    assert res.trial is not None
    assert res.trial.extra["control"]["max_commanded_N"] == pytest.approx(0.5)
    assert res.chosen_force_N == pytest.approx(0.5)


def test_a_stalled_joint_state_stream_is_a_sensor_timeout() -> None:
    """hsrb_interface keeps the last /hsrb/joint_states message: when the stream stops, the
    same effort used to be read as the grip force forever."""
    from graspstate.control.faults import SensorTimeout

    now = [0.0]
    stamp = types.SimpleNamespace(secs=100, nsecs=0)
    js = types.SimpleNamespace(header=types.SimpleNamespace(stamp=stamp),
                               name=["hand_motor_joint"], effort=[-0.035])
    g = HsrGripper(FakeGripper(), FakeWholeBody(js), monotonic=lambda: now[0])
    assert g.read_force() == pytest.approx(0.5)
    for _ in range(5):                 # publishing at 100 Hz: always fresh
        now[0] += 0.01
        stamp.nsecs += 10_000_000
        assert g.read_force() == pytest.approx(0.5)
    now[0] += 0.4                      # stalled, but within 0.5 s
    assert g.read_force() == pytest.approx(0.5)
    now[0] += 0.2
    with pytest.raises(SensorTimeout, match=r"joint_states has not changed for 0\.60 s"):
        g.read_force()
    stamp.secs += 1                    # the stream is back
    assert g.read_force() == pytest.approx(0.5)
    ros2 = types.SimpleNamespace(header=types.SimpleNamespace(
        stamp=types.SimpleNamespace(sec=5, nanosec=500_000_000)), name=[], effort=[])
    from graspstate.control.adapters.hsr import stamp_seconds

    assert stamp_seconds(ros2) == pytest.approx(5.5)
    assert stamp_seconds(js) == pytest.approx(101.05)
    assert stamp_seconds(FakeJointState([], [])) is None  # no header: not checked

"""HSR gripper adapter with a fake ``hsrb_interface`` that records calls (adapter logic only)."""

from __future__ import annotations

import subprocess
import sys
import types
from dataclasses import dataclass, field

import pytest

from graspstate.control.adapters.hsr import HsrGripper, hand_force_from_joint_state
from graspstate.control.faults import ActuatorFault, SensorFault
from graspstate.robot import Gripper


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

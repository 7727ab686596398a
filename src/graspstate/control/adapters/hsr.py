"""The Toyota HSR gripper through ``hsrb_interface`` (Gripper protocol), imported lazily.

``hsrb_interface`` is only imported when :class:`HsrGripper` is made without an explicit
gripper object, so the package imports and runs without ROS.

HSR limits this adapter respects (``hsrb_interface.end_effector.Gripper``):

- ``gripper.apply_force(effort, delicate=False, sync=True)`` takes the grip force in newtons,
  positive. Without ``delicate`` the force is sent as a hand-motor torque
  ``-effort * 0.07`` N m (0.07 m moment arm) on the ``grasp`` action, i.e. open-loop torque.
- ``delicate=True`` switches to the ``apply_force`` action (closed-loop force control) only
  below 0.8 N; at or above 0.8 N ``hsrb_interface`` warns and falls back to the torque path.
  Toyota documents force control as working well between 0.2 N and 0.6 N.
- ``grasp(effort)`` in N m (-1 < effort < 0) is deprecated in favour of ``apply_force``.
- The HSR has no grip-force sensor. :meth:`HsrGripper.read_force` estimates it from the
  hand motor's joint effort (``hand_motor_joint`` in ``/hsrb/joint_states``, N m) divided by
  the 0.07 m moment arm, or calls a ``force_reader`` you pass (e.g. a fingertip force
  estimate from XELA's calibrated forces). ``hsrb_interface`` keeps the last message it
  received, so a stalled ``/hsrb/joint_states`` would be read forever: when the message
  has a ``header.stamp`` that has not changed for ``force_stale_s`` (0.5 s; the HSR
  publishes at about 100 Hz) on the adapter's clock, ``read_force`` raises
  :class:`SensorTimeout` and the controller stops.

``delicate=None`` (default) uses force control below 0.8 N and the torque path above, as
``hsrb_interface`` itself would, without its warning; note the two paths differ, so a ramp
crossing 0.8 N changes controller. The adapter refuses any force above ``max_force_N``
(default 1.4 N) and any negative or non-finite force with :class:`ActuatorFault`
(``sent=False``), before anything reaches the robot.

With ``sync=True`` ``hsrb_interface`` waits for the action and, on Ctrl-C, cancels the goal
and returns *normally* (``except KeyboardInterrupt: client.cancel_goal()``). The adapter
notes a SIGINT during the call and raises KeyboardInterrupt after it, so the controller
stops (``interrupted``) instead of raising the force further; the cancelled goal is counted
in ``max_commanded_N``, not as the held level. Releases of ``hsrb_interface`` whose
``apply_force`` has no ``sync`` argument fail the first command (``actuator_fault``, the
``TypeError`` in its detail) and send nothing.
"""

from __future__ import annotations

import math
import signal
import threading
import time
from collections.abc import Callable
from typing import Any

from graspstate.control.faults import ActuatorFault, SensorFault, SensorTimeout

DELICATE_THRESHOLD_N = 0.8
HAND_MOMENT_ARM_M = 0.07
HAND_MOTOR_JOINT = "hand_motor_joint"
DEFAULT_MAX_FORCE_N = 1.4


class HsrGripper:
    """:class:`graspstate.robot.Gripper` on a Toyota HSR.

    ``gripper`` and ``whole_body`` are ``hsrb_interface`` items; when omitted they come from
    ``hsrb_interface.Robot()`` (``robot.get("gripper")``, ``robot.get("whole_body")``).
    ``sync=False`` (default) returns at once, as the Gripper protocol asks; the controller
    waits for the force to settle on its own clock.
    """

    def __init__(self, gripper: Any = None, whole_body: Any = None, *, robot: Any = None,
                 max_force_N: float = DEFAULT_MAX_FORCE_N, delicate: bool | None = None,
                 sync: bool = False,
                 force_reader: Callable[[], float] | None = None,
                 force_stale_s: float = 0.5,
                 monotonic: Callable[[], float] = time.monotonic) -> None:
        if not (math.isfinite(max_force_N) and max_force_N > 0):
            raise ValueError(f"max_force_N must be positive and finite, got {max_force_N!r}")
        if not force_stale_s > 0:
            raise ValueError(f"force_stale_s must be > 0, got {force_stale_s!r}")
        self.force_stale_s = float(force_stale_s)
        self._monotonic = monotonic
        self._stamp: float | None = None      # the joint state's last header stamp (s)
        self._stamp_seen_at = 0.0             # when it last changed, on the adapter's clock
        self.max_force_N = float(max_force_N)
        self.delicate = delicate
        self.sync = sync
        self.force_reader = force_reader
        if gripper is None or (whole_body is None and force_reader is None):
            if robot is None:
                import hsrb_interface  # lazily: only on a robot with ROS

                robot = hsrb_interface.Robot()
            self.robot = robot
            if gripper is None:
                gripper = robot.get("gripper")
            if whole_body is None and force_reader is None:
                whole_body = robot.get("whole_body")
        else:
            self.robot = robot
        self.gripper = gripper
        self.whole_body = whole_body
        self.commanded_N: float | None = None

    def uses_delicate(self, newtons: float) -> bool:
        """Whether a command of ``newtons`` goes through HSR's force-control path."""
        if self.delicate is None:
            return newtons < DELICATE_THRESHOLD_N
        return bool(self.delicate) and newtons < DELICATE_THRESHOLD_N

    def apply_force(self, newtons: float) -> None:
        force = float(newtons)
        if not math.isfinite(force) or force < 0:
            raise ActuatorFault(f"grip force must be finite and >= 0 N, got {newtons!r}; "
                                "not sent", sent=False)
        if force > self.max_force_N + 1e-12:
            raise ActuatorFault(f"grip force {force:g} N is above the maximum "
                                f"{self.max_force_N:g} N; not sent", sent=False)
        delicate = self.uses_delicate(force)
        try:
            if self.sync:
                _call_noting_ctrl_c(lambda: self.gripper.apply_force(force, delicate=delicate,
                                                                     sync=True))
            else:
                self.gripper.apply_force(force, delicate=delicate, sync=False)
        except Exception as exc:
            raise ActuatorFault(f"HSR gripper.apply_force({force:g}) failed: "
                                f"{type(exc).__name__}: {exc}") from exc
        self.commanded_N = force

    def read_force(self) -> float:
        if self.force_reader is not None:
            value = float(self.force_reader())
        else:
            joint_state = self.whole_body.joint_state
            self._check_fresh(joint_state)
            value = hand_force_from_joint_state(joint_state)
        if not math.isfinite(value):
            raise SensorFault(f"HSR grip force reading is not finite: {value!r}")
        return value

    def _check_fresh(self, joint_state: Any) -> None:
        """SensorTimeout when the joint state's ``header.stamp`` has not changed for
        ``force_stale_s`` (messages without a stamp are not checked)."""
        stamp = stamp_seconds(joint_state)
        if stamp is None:
            return
        now = self._monotonic()
        if stamp != self._stamp:
            self._stamp, self._stamp_seen_at = stamp, now
        elif now - self._stamp_seen_at > self.force_stale_s:
            raise SensorTimeout(
                f"/hsrb/joint_states has not changed for {now - self._stamp_seen_at:.2f} s "
                f"(header stamp {stamp:.3f} s; limit {self.force_stale_s:g} s): the joint "
                "state stream stalled, so the grip force reading is stale")

    def open(self, angle_rad: float = 1.2) -> None:
        """Open the hand (``gripper.command``; 1.2 rad is HSR's widest)."""
        self.gripper.command(float(angle_rad))


def _call_noting_ctrl_c(call: Callable[[], None]) -> None:
    """Run ``call``; raise KeyboardInterrupt afterwards if Ctrl-C came while it ran.

    ``hsrb_interface``'s ``sync=True`` wait catches KeyboardInterrupt, cancels the goal and
    returns normally, so without this a Ctrl-C during a command was lost and the ramp went
    on. Our SIGINT handler notes the signal and passes it to the previous one (rospy's, then
    Python's), so everything else still sees it. Signal handlers belong to the main thread;
    elsewhere ``call`` runs as is (Ctrl-C is delivered to the main thread anyway).
    """
    previous = signal.getsignal(signal.SIGINT)
    if previous is None or threading.current_thread() is not threading.main_thread():
        call()  # not a handler we could restore, or not ours to set
        return
    seen: list[bool] = []

    def on_sigint(signum: int, frame: Any) -> None:
        if previous is signal.SIG_IGN:
            return
        seen.append(True)
        if callable(previous):
            previous(signum, frame)
        else:  # SIG_DFL
            raise KeyboardInterrupt

    try:
        signal.signal(signal.SIGINT, on_sigint)
        call()
    finally:
        signal.signal(signal.SIGINT, previous)
    if seen:
        raise KeyboardInterrupt("Ctrl-C during gripper.apply_force (hsrb_interface cancelled "
                                "that goal and returned)")


def stamp_seconds(message: Any) -> float | None:
    """``header.stamp`` in seconds (ROS 1 ``secs``/``nsecs``, ROS 2 ``sec``/``nanosec``),
    or None when the message has none."""
    stamp = getattr(getattr(message, "header", None), "stamp", None)
    if stamp is None:
        return None
    for whole, frac in (("secs", "nsecs"), ("sec", "nanosec")):
        if hasattr(stamp, whole):
            return float(getattr(stamp, whole)) + float(getattr(stamp, frac, 0)) * 1e-9
    to_sec = getattr(stamp, "to_sec", None)
    return float(to_sec()) if callable(to_sec) else None


def hand_force_from_joint_state(joint_state: Any) -> float:
    """Grip force (N) = |hand_motor_joint effort (N m)| / 0.07 m, from a JointState message."""
    names = list(getattr(joint_state, "name", []))
    if HAND_MOTOR_JOINT not in names:
        raise SensorFault(f"joint state has no {HAND_MOTOR_JOINT!r} (joints: {names[:8]})")
    efforts = list(getattr(joint_state, "effort", []))
    index = names.index(HAND_MOTOR_JOINT)
    if index >= len(efforts):
        raise SensorFault(f"joint state has no effort for {HAND_MOTOR_JOINT!r}")
    return abs(float(efforts[index])) / HAND_MOMENT_ARM_M


__all__ = ["DELICATE_THRESHOLD_N", "HAND_MOMENT_ARM_M", "HsrGripper",
           "hand_force_from_joint_state", "stamp_seconds"]

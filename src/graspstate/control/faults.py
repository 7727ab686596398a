"""Faults a robot adapter reports to the controller, which then stops in a safe state.

The controller treats these, any exception from a sensor read, a non-finite value and a read
that takes longer than its timeout alike: it stops raising the force, holds the last level it
had commanded (never more), and records why in the closed-loop trial.
"""

from __future__ import annotations

from graspstate.errors import GraspstateError


class SensorFault(GraspstateError):
    """A sensor gave no usable reading (disconnected, stale, malformed or out of range)."""


class SensorTimeout(SensorFault):
    """No fresh reading arrived within the allowed time."""


class ActuatorFault(GraspstateError):
    """The gripper refused or failed a command.

    ``sent`` says whether the command may have reached the gripper: ``False`` when the
    adapter refused it before sending anything, ``True`` (the default, the safe assumption)
    when the robot SDK failed on it. The controller's ``max_commanded_N`` counts only the
    commands that may have been sent.
    """

    def __init__(self, *args: object, sent: bool = True) -> None:
        super().__init__(*args)
        self.sent = bool(sent)


__all__ = ["ActuatorFault", "SensorFault", "SensorTimeout"]

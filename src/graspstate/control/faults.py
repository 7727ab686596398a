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
    """The gripper refused or failed a command."""


__all__ = ["ActuatorFault", "SensorFault", "SensorTimeout"]

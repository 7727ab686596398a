"""Grasp control: the force adjuster on the robot protocols, robot adapters and faults.

:class:`ForceAdjuster` (paper §IV-C-3) raises the grip force step by step until the GSP
predicts the next step to be excessive; :mod:`graspstate.control.adapters` holds the real-robot
adapters (imported lazily, so this package works without ROS).
"""

from graspstate.control.faults import ActuatorFault, SensorFault, SensorTimeout
from graspstate.control.force_adjuster import ControlResult, ForceAdjuster, StepRecord

__all__ = ["ActuatorFault", "ControlResult", "ForceAdjuster", "SensorFault", "SensorTimeout",
           "StepRecord"]

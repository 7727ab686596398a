"""The simulated grasp rig: objects, mechanics, XELA sensor model, hand camera, SimRobot.

- :data:`OBJECTS` (parameter sets) and :data:`PAPER_OBJECTS` (the paper's three);
- :class:`SimRobot`: the robot protocols of :mod:`graspstate.robot` in simulated time;
- :func:`simulate_trial` / :func:`simulate_dataset`: recorded ramp trials with the physical
  ground truth as a ``human`` annotation by ``simulator`` and in ``extra["ground_truth"]``;
- :func:`trial_seed`: the seed of a dataset's trial; ``stream=FRESH_STREAM`` gives trials no
  dataset made with :func:`simulate_dataset` contains.

Equations and calibration: ``docs/simulator.md``.
"""

from graspstate.sim.objects import OBJECTS, PAPER_OBJECTS, ObjectParams, get_object
from graspstate.sim.rig import ObjectState, SimRobot
from graspstate.sim.trials import (
    DATASET_STREAM,
    FRESH_STREAM,
    simulate_dataset,
    simulate_trial,
    trial_seed,
)

__all__ = ["DATASET_STREAM", "FRESH_STREAM", "OBJECTS", "PAPER_OBJECTS", "ObjectParams",
           "ObjectState", "SimRobot", "get_object", "simulate_dataset", "simulate_trial",
           "trial_seed"]

"""Trials, annotations and the on-disk dataset store; importers and exporters."""

from graspstate.data.store import Dataset
from graspstate.data.trial import (
    DEFAULT_FORCE_STEPS_N,
    FINGERS,
    HUMAN,
    Annotation,
    Trial,
    trials_equal,
)

__all__ = ["DEFAULT_FORCE_STEPS_N", "FINGERS", "HUMAN", "Annotation", "Dataset", "Trial",
           "trials_equal"]

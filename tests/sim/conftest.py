"""Fixtures of the simulator tests: the default dataset's trials, simulated once."""

from __future__ import annotations

import pytest

from graspstate.data.trial import Trial
from graspstate.sim import PAPER_OBJECTS, simulate_trial, trial_seed


@pytest.fixture(scope="session")
def paper_trials() -> dict[str, list[Trial]]:
    """The trials ``graspstate simulate --seed 0`` writes (no video), by object."""
    return {o: [simulate_trial(o, seed=trial_seed(0, o, i), trial_id=f"trial_{i + 1:02d}",
                               render=False) for i in range(4)] for o in PAPER_OBJECTS}

"""Fixtures for the tuning tests: study runs on a journal file or a real PostgreSQL server."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from graspstate.data.store import Dataset
from graspstate.data.trial import Annotation, Trial

from . import fake_objective

# Spawned workers import the objective by name; the name depends on pytest's import mode.
FAKE_FACTORY = f"{fake_objective.__name__}:build"
BASE_PARAMS = {"n_units": 628, "input_scaling": 0.671, "spectral_radius": 0.366,
               "sparsity": 0.816, "sparsity_meaning": "fraction_zero", "leak_rate": 0.808,
               "ridge": 0.0045, "encoding": "ordinal", "seed": 0}


def ramp_trial(obj: str, trial_id: str, *, seed: int, grasp_step: int, deform_step: int,
               samples_per_step: int = 4, n_steps: int = 14, dt: float = 0.2) -> Trial:
    """A plausible raw-count force ramp: z rises after the grasp, faster after deformation."""
    rng = np.random.default_rng(seed)
    n = n_steps * samples_per_step
    step = np.repeat(np.arange(n_steps), samples_per_step)
    time_s = (np.arange(n) + 1) * dt
    force = np.repeat(0.1 * (np.arange(n_steps) + 1), samples_per_step) + rng.normal(0, 0.005, n)
    contact = np.clip(step - grasp_step + 1, 0, None) * rng.uniform(120, 180)
    contact += np.clip(step - deform_step + 1, 0, None) * rng.uniform(300, 500)
    tactile = 37400.0 + rng.normal(0, 3.0, (n, 2, 16, 3))
    tactile[:, 0, :, 2] += contact[:, None] * rng.uniform(0.8, 1.2, 16)
    tactile[:, 1, :, 2] += contact[:, None] * 0.9 * rng.uniform(0.8, 1.2, 16)
    ends = time_s[samples_per_step - 1::samples_per_step]
    ann = Annotation(t_grasp_s=float(ends[grasp_step] - dt / 2),
                     t_deform_s=float(ends[deform_step] - dt / 2), source="human",
                     author="tester", created_at="2026-01-01T00:00:00+00:00")
    return Trial(object=obj, trial_id=trial_id, time_s=time_s, force_N=force, step=step,
                 tactile=tactile, tactile_units="raw_counts", annotations=[ann])


def make_dataset(root: Path, n_objects: int = 3, n_trials: int = 4) -> Path:
    """A small dataset of ramps: per object its own grasp/deform steps, jittered per trial."""
    ds = Dataset.create(root)
    ds.add_trials([ramp_trial(f"obj{o}", f"trial_{k + 1:02d}", seed=10 * o + k,
                              grasp_step=2 + o + (k % 2), deform_step=8 + o - (k % 2))
                   for o in range(n_objects) for k in range(n_trials)])
    return root


@pytest.fixture(scope="session")
def tune_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_dataset(tmp_path_factory.mktemp("tune") / "ds")

"""Fixtures: a small dataset of hand-made trials (see synthetic.py), built once per session."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from graspstate.data.store import Dataset
from graspstate.video import ensure_composites

from .synthetic import make_trial

# (object, [(contact_step, deform_step), ...]); the first four per object are annotated
LAYOUT = {
    "rice_ball": [(3, 8), (2, 7), (3, 9), (4, 8), (3, 8), (2, 9)],
    "paper_cup": [(2, 10), (3, 9), (2, 11), (3, 10), (2, 10)],
}
N_ANNOTATED = 4


@pytest.fixture(scope="session")
def template_ds(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("template")
    ds = Dataset.create(root / "ds")
    trials = []
    for obj, plan in LAYOUT.items():
        for i, (c, d) in enumerate(plan):
            tid = f"trial_{i}" if i < N_ANNOTATED else f"new_{i}"
            trials.append(make_trial(root, obj, tid, contact_step=c, deform_step=d,
                                     seed=100 + i + 10 * len(obj), annotate=i < N_ANNOTATED))
    ds.add_trials(trials)
    for obj in LAYOUT:
        ensure_composites(ds, obj)
    return root / "ds"


@pytest.fixture
def ds(template_ds: Path, tmp_path: Path) -> Dataset:
    """A private copy (composites included) that a test may write to."""
    target = tmp_path / "ds"
    shutil.copytree(template_ds, target)
    return Dataset(target)

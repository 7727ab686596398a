"""Shared test fixtures: synthetic trials made by code, and the location of ../shared."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np
import pytest

from graspstate.data.trial import Annotation, Trial

REPO = Path(__file__).resolve().parents[1]


def shared_dir() -> Path:
    """``$GRASPSTATE_SHARED`` if set, else ``<repo>/../shared`` (present in CI, not for users)."""
    env = os.environ.get("GRASPSTATE_SHARED")
    return Path(env) if env else REPO.parent / "shared"


@pytest.fixture
def xela_sample_dir() -> Path:
    path = shared_dir() / "data" / "xela_real_sample"
    if not path.is_dir():
        pytest.skip(f"real XELA sample not available at {path}")
    return path


@pytest.fixture(scope="session")
def postgres_url() -> Iterator[str]:
    """``$GRASPSTATE_TEST_POSTGRES_URL`` (set by .ci/postgres.sh in CI), else a server that
    .ci/postgres.sh starts for this session; skipped only outside CI when none can be had."""
    url = os.environ.get("GRASPSTATE_TEST_POSTGRES_URL")
    if url:
        yield url
        return
    in_ci = os.environ.get("CI", "").lower() not in ("", "0", "false")
    if in_ci:
        pytest.fail("CI: GRASPSTATE_TEST_POSTGRES_URL is not set; .ci/postgres.sh could not "
                    "start a PostgreSQL server (see its messages above the test output)")
    # Outside CI: let the same script start a private server (never installing packages),
    # kept alive while its shell waits on stdin; closing stdin ends the shell, whose EXIT trap
    # stops the server.
    proc = subprocess.Popen(
        ["bash", "-c", "source .ci/postgres.sh >&2 && [ -n \"${GRASPSTATE_TEST_POSTGRES_URL:-}\" ]"
                       " && echo \"$GRASPSTATE_TEST_POSTGRES_URL\" && read -r _"],
        cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True, env={**os.environ, "GRASPSTATE_PG_NO_INSTALL": "1"})
    assert proc.stdout is not None and proc.stdin is not None
    line = proc.stdout.readline().strip()
    if not line:
        err = proc.communicate(timeout=60)[1].strip().splitlines()
        pytest.skip("no PostgreSQL server could be started outside CI: "
                    + (err[-1] if err else "no message from .ci/postgres.sh"))
    try:
        yield line
    finally:
        proc.stdin.close()
        proc.wait(timeout=60)


def synthetic_trial(object_name: str = "rice_ball", trial_id: str = "trial_01", *,
                    seed: int = 0, samples_per_step: int = 5, n_steps: int = 14,
                    grasp_step: int = 3, deform_step: int = 9, dt: float = 0.2,
                    units: str = "raw_counts", annotate: bool = True) -> Trial:
    """A plausible raw-count ramp: z rises after grasp, faster after deformation."""
    rng = np.random.default_rng(seed)
    n = n_steps * samples_per_step
    step = np.repeat(np.arange(n_steps), samples_per_step)
    time_s = (np.arange(n) + 1) * dt
    force = np.repeat(0.1 * (np.arange(n_steps) + 1), samples_per_step) + rng.normal(0, 0.005, n)
    contact = np.clip(step - grasp_step + 1, 0, None) * 150.0
    contact += np.clip(step - deform_step + 1, 0, None) * 400.0
    base = 37400.0 if units == "raw_counts" else 0.0
    tactile = base + rng.normal(0, 2.0, (n, 2, 16, 3))
    tactile[:, 0, :, 2] += contact[:, None] * rng.uniform(0.8, 1.2, 16)
    tactile[:, 1, :, 2] += contact[:, None] * 0.9 * rng.uniform(0.8, 1.2, 16)
    t_step_end = time_s[samples_per_step - 1::samples_per_step]
    annotations = []
    if annotate:
        annotations.append(Annotation(
            t_grasp_s=float(t_step_end[grasp_step] - dt / 2),
            t_deform_s=float(t_step_end[deform_step] - dt / 2),
            source="human", author="tester", created_at="2026-01-01T00:00:00+00:00"))
    return Trial(object=object_name, trial_id=trial_id, time_s=time_s, force_N=force,
                 step=step, tactile=tactile, tactile_units=units, annotations=annotations)


@pytest.fixture
def make_trial() -> Callable[..., Trial]:
    return synthetic_trial


@pytest.fixture
def stub_demo_training(monkeypatch: pytest.MonkeyPatch) -> None:
    """The demo's predictor stages replaced by fast stand-ins with canned results (they have
    tests of their own): predictability 1.0 everywhere, a model that saves an empty folder,
    and a stability run whose every trial holds and carries."""
    import graspstate.evaluation.gsp as gsp
    import graspstate.evaluation.stability as st

    class Model:
        def save(self, path: Path) -> None:
            path.mkdir()

    def run_stability(model, objects, **kw):
        if kw.get("figure") is not None:
            kw["figure"].write_bytes(b"png")
        entries = [{"object": o, "trial_id": "cl-1", "_truth": np.array([0, 1, 2]),
                    "_pred": np.array([0, 1, 2]), "in_appropriate_interval": True,
                    "transport_success": True, "chosen_force_N": 0.5} for o in objects]
        return {"trials": [{k: v for k, v in e.items() if k[0] != "_"} for e in entries],
                **st.summarize(entries)}

    monkeypatch.setattr(gsp, "prepare", lambda data: data)
    monkeypatch.setattr(gsp, "predictability", lambda data, params, n_folds: {
        "per_object": {o: {"accuracy": 1.0, "f1": 1.0, "iou_appropriate": 1.0}
                       for o in data}})
    monkeypatch.setattr(st, "fit_predictor", lambda ds, objects, params: Model())
    monkeypatch.setattr(st, "run_stability", run_stability)

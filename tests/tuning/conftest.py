"""Fixtures for the tuning tests: study runs on a journal file or a real PostgreSQL server."""

from __future__ import annotations

import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import pytest

from . import fake_objective

REPO = Path(__file__).resolve().parents[2]
# Spawned workers import the objective by name; the name depends on pytest's import mode.
FAKE_FACTORY = f"{fake_objective.__name__}:build"
BASE_PARAMS = {"n_units": 628, "input_scaling": 0.671, "spectral_radius": 0.366,
               "sparsity": 0.816, "sparsity_meaning": "fraction_zero", "leak_rate": 0.808,
               "ridge": 0.0045, "encoding": "ordinal", "seed": 0}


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
    # Outside CI: let the same script start a private server, kept alive while its shell waits
    # on stdin; closing stdin ends the shell, whose EXIT trap stops the server.
    proc = subprocess.Popen(
        ["bash", "-c", "source .ci/postgres.sh >&2 && [ -n \"${GRASPSTATE_TEST_POSTGRES_URL:-}\" ]"
                       " && echo \"$GRASPSTATE_TEST_POSTGRES_URL\" && read -r _"],
        cwd=REPO, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
        text=True)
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

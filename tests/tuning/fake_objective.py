"""A cheap deterministic objective for the storage tests (imported by spawned workers).

It is a smooth bowl in the searched log-parameters with a different offset per fold, so TPE
and the pruner behave as on a real objective. ``build`` waits (up to a minute) until every
worker named in ``<dataset>/expect_workers`` has built its objective, so a test with two
workers really has two processes competing for trials from the first trial on.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any


class BowlObjective:
    n_folds = 4

    def fold_errors(self, params: Mapping[str, Any], fold: int) -> tuple[float, int]:
        d = (math.log(params["n_units"] / 300) ** 2 + math.log(params["ridge"] / 1e-3) ** 2 / 20
             + (params["leak_rate"] - 0.6) ** 2 + math.log(params["spectral_radius"] / 0.5) ** 2)
        time.sleep(0.01)
        return (d + 0.01 * (fold + 1)) * 14, 14


def build(dataset: Path) -> BowlObjective:
    expect_file = dataset / "expect_workers"
    if expect_file.is_file():
        expected = int(expect_file.read_text())
        (dataset / f"worker-{os.getpid()}").touch()
        deadline = time.monotonic() + 60
        while len(list(dataset.glob("worker-*"))) < expected and time.monotonic() < deadline:
            time.sleep(0.05)
    return BowlObjective()


class ThreadRecordingObjective(BowlObjective):
    """The bowl, noting the BLAS thread counts in effect while a fold is scored."""

    def __init__(self, dataset: Path) -> None:
        self.log = dataset / "blas_threads"

    def fold_errors(self, params: Mapping[str, Any], fold: int) -> tuple[float, int]:
        from threadpoolctl import threadpool_info

        counts = {str(p["num_threads"]) for p in threadpool_info() if p["user_api"] == "blas"}
        with open(self.log, "a") as fh:
            fh.write(",".join(sorted(counts)) + "\n")
        return super().fold_errors(params, fold)


def build_thread_recording(dataset: Path) -> ThreadRecordingObjective:
    return ThreadRecordingObjective(dataset)

"""Simulated tactile statistics fall inside the ranges docs/simulator.md states (measured
there on the real XELA sample), and so do the real sample's own statistics."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from graspstate.data.trial import Trial
from graspstate.data.xela import read_xela_sensor_csv
from graspstate.sim.calibration import parse_calibration_block, sensor_statistics, summarize

DOC = Path(__file__).resolve().parents[2] / "docs" / "simulator.md"


@pytest.fixture(scope="module")
def ranges() -> dict[str, tuple[float, float]]:
    return parse_calibration_block(DOC.read_text(encoding="utf-8"))


def _check(stats: dict, ranges: dict[str, tuple[float, float]]) -> list[str]:
    return [f"{k}={stats[k]:.2f} not in [{lo}, {hi}]" for k, (lo, hi) in ranges.items()
            if not lo <= stats[k] <= hi]


def test_simulated_statistics_within_documented_ranges(
        paper_trials: dict[str, list[Trial]], ranges: dict[str, tuple[float, float]]) -> None:
    stats = summarize(sensor_statistics(t.tactile[:, f]) for trials in paper_trials.values()
                      for t in trials for f in (0, 1))
    assert len(ranges) >= 10
    assert _check(stats, ranges) == []


def test_real_sample_within_documented_ranges(xela_sample_dir: Path,
                                              ranges: dict[str, tuple[float, float]]) -> None:
    episodes = sorted(p for p in xela_sample_dir.iterdir() if (p / "xela_sensor1.csv").is_file())
    stats = summarize(sensor_statistics(read_xela_sensor_csv(ep / f"xela_sensor{k}.csv"))
                      for ep in episodes for k in (1, 2))
    assert stats["recordings"] == 6
    assert _check(stats, ranges) == []


def test_statistics_measure_what_they_say() -> None:
    """Independent check on a synthetic recording with known noise, drift and contact."""
    rng = np.random.default_rng(0)
    n = 400
    counts = np.full((n, 16, 3), 1000.0)
    counts += rng.normal(0.0, 2.0, counts.shape)              # diff std = 2 * sqrt(2)
    counts[:, :, 2] -= np.linspace(0.0, 20.0, n)[:, None]     # drift to -20 by the end
    counts[300:, :8, 2] += 1600.0                             # contact on half the taxels
    s = sensor_statistics(counts)
    assert s["contact_index"] == 300
    assert s["noise_z"] == pytest.approx(2.0 * np.sqrt(2.0), rel=0.1)
    assert -30.0 < np.median(s["drift_min_per_taxel"]) < -15.0
    assert s["mean_z_rise_max"] == pytest.approx(800.0 - 20.0, abs=15.0)


def test_calibration_block_is_required() -> None:
    with pytest.raises(ValueError, match="calibration"):
        parse_calibration_block("no block here")

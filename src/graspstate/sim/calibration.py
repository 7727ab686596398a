"""Statistics of XELA uSkin recordings, measured the same way on real logs and simulated trials.

For one sensor's recording ``counts`` (N, 16, 3) raw counts:

- contact index ``c``: first sample whose mean z exceeds the mean z of the first
  ``REST_SAMPLES`` samples by more than ``CONTACT_THRESHOLD`` counts (N if never);
- baselines: median over the first ``REST_SAMPLES`` samples, per taxel and axis;
- rest noise: per taxel and axis, the standard deviation of sample-to-sample differences over
  the samples before contact (``std(diff(v[:c]))``), then the median over taxels;
- drift below the first sample before contact: per taxel ``min(z[:c] - z[0])``;
- contact rise: ``max(mean_z - mean_z_rest)`` over the recording, and the largest single
  taxel rise ``max(z - z_rest)``.

``scripts/measure_xela_sample.py`` prints these for the real sample; ``docs/simulator.md``
lists them with the ranges the simulator is tested against.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any

import numpy as np

REST_SAMPLES = 10
CONTACT_THRESHOLD = 30.0


def sensor_statistics(counts: np.ndarray) -> dict[str, Any]:
    """Statistics of one sensor's recording (N, 16, 3); see the module doc."""
    counts = np.asarray(counts, dtype=np.float64)
    if counts.ndim != 3 or counts.shape[1:] != (16, 3):
        raise ValueError(f"expected (N, 16, 3) counts, got {counts.shape}")
    if counts.shape[0] < REST_SAMPLES + 2:
        raise ValueError("recording too short for rest statistics")
    z = counts[:, :, 2]
    rest = np.median(counts[:REST_SAMPLES], axis=0)
    mean_z = z.mean(axis=1)
    rise = mean_z - mean_z[:REST_SAMPLES].mean()
    above = np.flatnonzero(rise > CONTACT_THRESHOLD)
    c = int(above[0]) if above.size else counts.shape[0]
    pre = counts[:max(c, REST_SAMPLES + 2)]
    noise = np.median(np.std(np.diff(pre, axis=0), axis=0), axis=0)
    drift = (pre[:, :, 2] - pre[0, :, 2]).min(axis=0)
    return {
        "samples": int(counts.shape[0]),
        "contact_index": c,
        "z_baseline": float(np.median(rest[:, 2])),
        "z_taxel_spread": float(np.std(rest[:, 2])),
        "x_baseline": float(np.median(rest[:, 0])),
        "y_baseline": float(np.median(rest[:, 1])),
        "noise_x": float(noise[0]), "noise_y": float(noise[1]), "noise_z": float(noise[2]),
        "drift_min_per_taxel": drift.tolist(),
        "mean_z_rise_max": float(rise.max()),
        "taxel_rise_max": float((z - rest[None, :, 2]).max()),
    }


def summarize(stats: Iterable[dict[str, Any]]) -> dict[str, Any]:
    """Pool per-recording statistics: medians, ranges, drift median and 10th percentile."""
    stats = list(stats)
    if not stats:
        raise ValueError("no recordings")
    drift = np.concatenate([np.asarray(s["drift_min_per_taxel"]) for s in stats])
    def col(key: str) -> np.ndarray:
        return np.asarray([s[key] for s in stats], dtype=np.float64)
    return {
        "recordings": len(stats),
        "z_baseline_median": float(np.median(col("z_baseline"))),
        "z_taxel_spread_median": float(np.median(col("z_taxel_spread"))),
        "x_baseline_median": float(np.median(col("x_baseline"))),
        "y_baseline_median": float(np.median(col("y_baseline"))),
        "noise_z_median": float(np.median(col("noise_z"))),
        "noise_xy_median": float(np.median(np.r_[col("noise_x"), col("noise_y")])),
        "drift_median": float(np.median(drift)),
        "drift_p10": float(np.percentile(drift, 10)),
        "mean_z_rise_min": float(col("mean_z_rise_max").min()),
        "mean_z_rise_max": float(col("mean_z_rise_max").max()),
        "taxel_rise_median": float(np.median(col("taxel_rise_max"))),
        "taxel_rise_max": float(col("taxel_rise_max").max()),
    }


def parse_calibration_block(text: str) -> dict[str, tuple[float, float]]:
    """The acceptance ranges from the fenced ``calibration`` block of docs/simulator.md.

    Each line ``name: low high``; ``#`` starts a comment.
    """
    lines = text.splitlines()
    try:
        start = next(i for i, line in enumerate(lines) if line.strip() == "```calibration")
    except StopIteration:
        raise ValueError("no ```calibration block") from None
    out: dict[str, tuple[float, float]] = {}
    for line in lines[start + 1:]:
        if line.strip().startswith("```"):
            break
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        name, _, rest = body.partition(":")
        lo, hi = (float(v) for v in rest.split())
        out[name.strip()] = (lo, hi)
    return out

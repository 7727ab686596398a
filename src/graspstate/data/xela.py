"""XELA uSkin CSV logs: one file per sensor, columns ``txl1_x, txl1_y, txl1_z, ...,
txl16_z`` (raw Hall-effect counts, taxel 1 top-left, row by row), an optional time column
(``time_s``, ``time`` or ``timestamp``; seconds, made relative to the first row) or rows at an
even rate (``--rate-hz``, or ``frequency_hz`` of an episode's ``meta_data.csv``).

XELA logs carry no grip force. A trial needs one, so the importer either reads a force log
(``time_s, force_N[, step]``, interpolated to the tactile rows; steps from its ``step``
column or from the force steps it crosses) or, with ``commanded_ramp=True``, splits the
recording into equal-duration steps and records each step's *commanded* force, saying so in
the trial's notes.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspstate.data.tabular import read_numeric_csv
from graspstate.data.trial import DEFAULT_FORCE_STEPS_N, N_TAXELS, Trial
from graspstate.errors import InputError

XELA_COLUMNS: list[str] = [f"txl{t}_{a}" for t in range(1, N_TAXELS + 1) for a in "xyz"]
TIME_COLUMNS = ("time_s", "time", "timestamp")


@dataclass(frozen=True)
class XelaLog:
    """One sensor's rows: raw counts (N, 16, 3) and, if the file had one, times (N,)."""

    counts: np.ndarray
    time_s: np.ndarray | None
    path: Path


def read_xela_log(path: str | Path) -> XelaLog:
    path = Path(path)
    if not path.is_file():
        raise InputError("no such file", file=path)
    with open(path, newline="", encoding="utf-8") as fh:
        header = next(csv.reader(fh), None)
    if header is None:
        raise InputError("file is empty", file=path)
    header = [h.strip() for h in header]
    taxel_cols = [h for h in header if h.startswith("txl")]
    if len(taxel_cols) != len(XELA_COLUMNS):
        raise InputError(f"expected {len(XELA_COLUMNS)} taxel columns (16 taxels x 3 axes)",
                         file=path, field="columns", value=len(taxel_cols))
    time_cols = [c for c in header if c in TIME_COLUMNS]
    _, cols = read_numeric_csv(path, required=XELA_COLUMNS, optional=tuple(time_cols))
    n = cols["txl1_x"].shape[0]
    counts = np.column_stack([cols[c] for c in XELA_COLUMNS]).reshape(n, N_TAXELS, 3)
    times = None
    if time_cols:
        times = cols[time_cols[0]] - cols[time_cols[0]][0]
        bad = np.flatnonzero(np.diff(times) <= 0)
        if bad.size:
            raise InputError(f"must be strictly increasing (row {bad[0] + 3})", file=path,
                             field=time_cols[0], value=float(cols[time_cols[0]][bad[0] + 1]))
    return XelaLog(counts, times, path)


def read_xela_sensor_csv(path: str | Path) -> np.ndarray:
    """Raw counts (N, 16, 3) of one XELA sensor log."""
    return read_xela_log(path).counts


def read_episode_rate(meta_path: str | Path) -> float:
    """``frequency_hz`` of an episode's ``meta_data.csv``."""
    meta_path = Path(meta_path)
    with open(meta_path, newline="", encoding="utf-8") as fh:
        rows = list(csv.DictReader(fh))
    if not rows or "frequency_hz" not in rows[0]:
        raise InputError("missing column", file=meta_path, field="frequency_hz")
    try:
        rate = float(rows[0]["frequency_hz"])
    except ValueError:
        raise InputError("not a number", file=meta_path, field="frequency_hz",
                         value=rows[0]["frequency_hz"]) from None
    if not np.isfinite(rate) or rate <= 0:
        raise InputError("must be positive", file=meta_path, field="frequency_hz", value=rate)
    return rate


def xela_trial(left: str | Path, right: str | Path, *, object: str, trial_id: str,
               rate_hz: float | None = None, force_log: str | Path | None = None,
               commanded_ramp: bool = False,
               force_steps_N: tuple[float, ...] = DEFAULT_FORCE_STEPS_N,
               notes: str = "") -> Trial:
    """Build a raw-count Trial from a left and a right XELA log."""
    lg, rg = read_xela_log(left), read_xela_log(right)
    if lg.counts.shape[0] != rg.counts.shape[0]:
        raise InputError(f"left has {lg.counts.shape[0]} rows, right has "
                         f"{rg.counts.shape[0]}", file=rg.path, field="rows",
                         value=rg.counts.shape[0])
    n = lg.counts.shape[0]
    if lg.time_s is not None:
        time_s = lg.time_s
    elif rate_hz is not None:
        if not np.isfinite(rate_hz) or rate_hz <= 0:
            raise InputError("must be positive", field="rate_hz", value=rate_hz)
        time_s = np.arange(n, dtype=np.float64) / rate_hz
    else:
        raise InputError("no time column; give a rate (--rate-hz or an episode meta_data.csv)",
                         file=lg.path, field="time_s")
    if force_log is not None and commanded_ramp:
        raise InputError("give a force log or commanded_ramp, not both", field="force_log",
                         value=str(force_log))
    if force_log is not None:
        force, step = _force_from_log(Path(force_log), time_s, force_steps_N)
        note = notes
    elif commanded_ramp:
        k = len(force_steps_N)
        if n < k:
            raise InputError(f"{n} rows cannot make {k} steps", file=lg.path, field="rows",
                             value=n)
        step = np.minimum((np.arange(n) * k) // n, k - 1).astype(np.int64)
        force = np.asarray(force_steps_N, dtype=np.float64)[step]
        note = (notes + " " if notes else "") + (
            "force_N is the commanded ramp split evenly over the recording; "
            "the log had no force channel.")
    else:
        raise InputError("XELA logs carry no force: give a force log (time_s,force_N[,step]) "
                         "or choose the commanded ramp", field="force_log")
    tactile = np.stack([lg.counts, rg.counts], axis=1)
    trial = Trial(object=object, trial_id=trial_id, time_s=time_s, force_N=force, step=step,
                  tactile=tactile, tactile_units="raw_counts", force_steps_N=force_steps_N,
                  sensor_model="xela_uskin_4x4", notes=note)
    return trial.validate(lg.path)


def _force_from_log(path: Path, time_s: np.ndarray,
                    force_steps_N: tuple[float, ...]) -> tuple[np.ndarray, np.ndarray]:
    _, cols = read_numeric_csv(path, required=["time_s", "force_N"], optional=("step",))
    t = cols["time_s"]
    bad = np.flatnonzero(np.diff(t) <= 0)
    if bad.size:
        raise InputError(f"must be strictly increasing (row {bad[0] + 3})", file=path,
                         field="time_s", value=float(t[bad[0] + 1]))
    force = np.interp(time_s, t, cols["force_N"])
    if "step" in cols:
        idx = np.clip(np.searchsorted(t, time_s, side="right") - 1, 0, t.size - 1)
        step = cols["step"][idx]
        if np.any(step != np.round(step)):
            raise InputError("step must be an integer", file=path, field="step")
        return force, step.astype(np.int64)
    # No markers: a sample belongs to the highest force step its force has reached.
    steps = np.asarray(force_steps_N)
    reached = np.maximum.accumulate(force)
    step = np.clip(np.searchsorted(steps, reached + 1e-9, side="right") - 1, 0, steps.size - 1)
    return force, step.astype(np.int64)

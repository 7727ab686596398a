"""XELA uSkin CSV logs: one file per sensor, columns ``txl1_x, txl1_y, txl1_z, ...,
txl16_z`` (raw Hall-effect counts, taxel 1 top-left, row by row), an optional time column
(``time_s``, ``time`` or ``timestamp``; seconds, made relative to the first row) or rows at an
even rate (``--rate-hz``, or ``frequency_hz`` of an episode's ``meta_data.csv``; the trial's notes
say which rate and where it came from). A rate given for logs that have a time column must agree
with it within :data:`RATE_TOLERANCE` (5 %), or the import is refused naming both. A file without
the 48 taxel columns (an episode's ``meta_data.csv`` given as a sensor log) is refused as "not a
XELA sensor log", naming the columns it has and the ones expected.

Counts must be uint16 (0..65535) and may not move by half that range from one row to the next
(a count wrapping past 65535, a taxel dropping out to 0 and back): such a log is refused with
its file, column, row and value rather than turned into thousands of counts of "contact".

XELA logs carry no grip force. A trial needs one, so the importer either reads a force log
(``time_s, force_N[, step]`` on the tactile loggers' clock, interpolated to the tactile rows)
or, with ``commanded_ramp=True``, splits the recording into equal-duration steps and records
each step's *commanded* force, saying so in the trial's notes. Without a time column the force
log's ``time_s`` counts from the first tactile row.

Steps come from the force log's ``step`` column or, without one, from its measured force: a
sample's step is the number of midpoints ``(f_k + f_k+1) / 2`` of ``force_steps_N`` below the
running maximum of the force (over the rows in effect from the first tactile sample on). Noise
or settling low or high by less than half a gap, overshoot above the top step, uneven ladders
and a release inside the recording (the maximum holds) all keep the commanded step. The
recording must start in step 0 and no step may be shorter than one tactile sample; errors name
the force log's row and value.

A force that is negative while the tactile logs record (negative throughout, or never above
step 1's midpoint and further below zero than above it) is refused with the row and value of
its most negative row: a load cell that reports compression as negative, to be negated. A
force log whose steps come from its measured force and that never reaches step 1's midpoint
is refused too (a force in other units, a wrong ladder). A force log that
reaches only k of the ladder's N steps is imported (a ramp stopped early is a trial) and says
so in the trial's notes (:func:`partial_ramp_note`), which ``graspstate import xela`` prints.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspstate.data.tabular import (
    check_seconds,
    check_separator,
    is_step_level,
    read_csv_header,
    read_numeric_csv,
    read_text,
)
from graspstate.data.trial import DEFAULT_FORCE_STEPS_N, N_TAXELS, Trial, check_force_scale
from graspstate.errors import InputError

XELA_COLUMNS: list[str] = [f"txl{t}_{a}" for t in range(1, N_TAXELS + 1) for a in "xyz"]
TIME_COLUMNS = ("time_s", "time", "timestamp")
COUNT_RANGE = (0, 65535)  # XELA raw counts are uint16
# A rate given for logs with a time column may differ from the column's own rate by this much
# (the CLI applies the same bound between --rate-hz and an episode's frequency_hz).
RATE_TOLERANCE = 0.05


@dataclass(frozen=True)
class XelaLog:
    """One sensor's rows: raw counts (N, 16, 3) and, if the file had one, times (N,).

    ``time_s`` starts at 0; ``t0_s`` is the file's first timestamp (0 without a time column),
    so ``time_s + t0_s`` is the logger's own clock.
    """

    counts: np.ndarray
    time_s: np.ndarray | None
    path: Path
    t0_s: float = 0.0
    time_column: str | None = None


def read_xela_log(path: str | Path) -> XelaLog:
    path = Path(path)
    if not path.is_file():
        raise InputError("no such file", file=path)
    header = read_csv_header(path)  # the header alone: read_numeric_csv parses the rows
    if header is None:
        raise InputError("file is empty", file=path)
    header = [h.strip() for h in header]
    check_separator(path, header)
    taxel_cols = [h for h in header if h.startswith("txl")]
    if len(taxel_cols) != len(XELA_COLUMNS):
        _not_a_xela_log(path, header, taxel_cols)
    time_cols = [c for c in header if c in TIME_COLUMNS]
    _, cols = read_numeric_csv(path, required=XELA_COLUMNS, optional=tuple(time_cols))
    n = cols["txl1_x"].shape[0]
    counts = np.column_stack([cols[c] for c in XELA_COLUMNS]).reshape(n, N_TAXELS, 3)
    _check_counts(path, counts)
    times = None
    t0 = 0.0
    if time_cols:
        t0 = float(cols[time_cols[0]][0])
        times = cols[time_cols[0]] - t0
        bad = np.flatnonzero(np.diff(times) <= 0)
        if bad.size:
            raise InputError(f"must be strictly increasing (row {bad[0] + 3})", file=path,
                             field=time_cols[0], value=float(cols[time_cols[0]][bad[0] + 1]))
        check_seconds(path, time_cols[0], times)
    return XelaLog(counts, times, path, t0, time_cols[0] if time_cols else None)


def _not_a_xela_log(path: Path, header: list[str], taxel_cols: list[str]) -> None:
    """A file without the 48 taxel columns: say what it is not and what was expected."""
    expected = (f"expected the {len(XELA_COLUMNS)} taxel columns {XELA_COLUMNS[0]}, "
                f"{XELA_COLUMNS[1]}, ..., {XELA_COLUMNS[-1]} (16 taxels x 3 axes) and "
                "optionally a time column")
    if not taxel_cols:
        hint = ""
        if "frequency_hz" in header:
            hint = ("; this is an episode's meta_data.csv: give the episode folder, or its "
                    "xela_sensor1.csv (left) and xela_sensor2.csv (right) as --left/--right")
        elif any(h.startswith(("position_", "velocity_")) for h in header):
            hint = ("; this looks like an episode's robot_state.csv: the sensor logs are "
                    "xela_sensor1.csv (left) and xela_sensor2.csv (right)")
        raise InputError(f"not a XELA sensor log: it has no taxel column; {expected}{hint}",
                         file=path, field="columns", value=header)
    raise InputError(f"not a XELA sensor log: {len(taxel_cols)} taxel columns; {expected}",
                     file=path, field="columns", value=header)


def _check_counts(path: Path, counts: np.ndarray) -> None:
    """Raw counts are uint16 (0..65535), and no count moves by half that range from one row to
    the next: a negative count is a log that stored them as signed int16, and such a jump is
    a count wrapping past 65535 or a taxel dropping out (reading 0) and coming back. Either
    would pass into the baseline or the features as thousands of counts of 'contact'."""
    flat = counts.reshape(counts.shape[0], -1)
    low, high = COUNT_RANGE
    bad = np.argwhere((flat < low) | (flat > high))
    if bad.size:
        i, c = (int(v) for v in bad[0])
        hint = (": a uint16 count stored as signed int16? add 65536 to the negative ones"
                if flat[i, c] < 0 else "")
        raise InputError(f"raw count outside the XELA range {low}..{high} (row {i + 2}){hint}",
                         file=path, field=XELA_COLUMNS[c], value=float(flat[i, c]))
    jump = np.argwhere(np.abs(np.diff(flat, axis=0)) > (high + 1) / 2)
    if jump.size:
        i, c = (int(v) for v in jump[0])
        a, b = float(flat[i, c]), float(flat[i + 1, c])
        raise InputError(f"jumps by {b - a:+.0f} counts from row {i + 2} to row {i + 3} "
                         f"({a:g} to {b:g}), more than half the 16-bit range in one sample: "
                         "the count wrapped past 65535, or the taxel dropped out (0) or came "
                         "back", file=path, field=XELA_COLUMNS[c], value=b)


def read_xela_sensor_csv(path: str | Path) -> np.ndarray:
    """Raw counts (N, 16, 3) of one XELA sensor log."""
    return read_xela_log(path).counts


def read_episode_rate(meta_path: str | Path) -> float:
    """``frequency_hz`` of an episode's ``meta_data.csv``."""
    meta_path = Path(meta_path)
    rows = list(csv.reader(io.StringIO(read_text(meta_path), newline="")))
    rows = [r for r in rows if any(c.strip() for c in r)]
    header = [h.strip() for h in rows[0]] if rows else []
    if "frequency_hz" not in header:
        raise InputError("missing column", file=meta_path, field="frequency_hz")
    if len(rows) < 2:
        raise InputError("file has a header but no data rows", file=meta_path,
                         field="frequency_hz")
    col = header.index("frequency_hz")
    if col >= len(rows[1]):
        raise InputError(f"row 2 has {len(rows[1])} values, header has {len(header)}",
                         file=meta_path, field="frequency_hz")
    cell = rows[1][col]
    try:
        rate = float(cell)
    except ValueError:
        raise InputError("not a number", file=meta_path, field="frequency_hz",
                         value=cell) from None
    if not np.isfinite(rate) or rate <= 0:
        raise InputError("must be positive", file=meta_path, field="frequency_hz", value=rate)
    return rate


def xela_trial(left: str | Path, right: str | Path, *, object: str, trial_id: str,
               rate_hz: float | None = None, force_log: str | Path | None = None,
               commanded_ramp: bool = False,
               force_steps_N: tuple[float, ...] = DEFAULT_FORCE_STEPS_N,
               notes: str = "", rate_source: str = "rate_hz") -> Trial:
    """Build a raw-count Trial from a left and a right XELA log.

    ``rate_hz`` times rows of logs without a time column; ``rate_source`` says where it came
    from (``--rate-hz``, an episode's ``meta_data.csv``), for the trial's notes and errors.
    Logs with a time column keep their times, and a ``rate_hz`` that disagrees with them by
    more than :data:`RATE_TOLERANCE` is an error naming both.
    """
    lg, rg = read_xela_log(left), read_xela_log(right)
    if lg.counts.shape[0] != rg.counts.shape[0]:
        raise InputError(f"left has {lg.counts.shape[0]} rows, right has "
                         f"{rg.counts.shape[0]}", file=rg.path, field="rows",
                         value=rg.counts.shape[0])
    n = lg.counts.shape[0]
    _check_rows_pair(lg, rg)
    if rate_hz is not None and (not np.isfinite(rate_hz) or rate_hz <= 0):
        raise InputError("must be positive", field="rate_hz", value=rate_hz)
    said: list[str] = [notes] if notes else []
    if lg.time_s is not None:
        time_s = lg.time_s
        if rate_hz is not None:
            _check_rate_matches_times(lg, rate_hz, rate_source)
    elif rate_hz is not None:
        time_s = np.arange(n, dtype=np.float64) / rate_hz
        said.append(f"time_s: the XELA logs have no time column; rows evenly spaced at "
                    f"{rate_hz:.6g} Hz ({rate_source}).")
    else:
        raise InputError("no time column; give a rate (--rate-hz or an episode meta_data.csv)",
                         file=lg.path, field="time_s")
    if force_log is not None and commanded_ramp:
        raise InputError("give a force log or commanded_ramp, not both", field="force_log",
                         value=str(force_log))
    if force_log is not None:
        force, step = _force_from_log(Path(force_log), time_s, force_steps_N, lg.t0_s)
        said.append(f"force_N and steps from the force log {Path(force_log).name}.")
        partial = partial_ramp_note(step, force, force_steps_N)
        if partial is not None:
            said.append(partial)
    elif commanded_ramp:
        k = len(force_steps_N)
        if n < k:
            raise InputError(f"{n} rows cannot make {k} steps", file=lg.path, field="rows",
                             value=n)
        step = np.minimum((np.arange(n) * k) // n, k - 1).astype(np.int64)
        force = np.asarray(force_steps_N, dtype=np.float64)[step]
        said.append("force_N is the commanded ramp split evenly over the recording; "
                    "the log had no force channel.")
    else:
        raise InputError("XELA logs carry no force: give a force log (time_s,force_N[,step]) "
                         "or choose the commanded ramp", field="force_log")
    tactile = np.stack([lg.counts, rg.counts], axis=1)
    trial = Trial(object=object, trial_id=trial_id, time_s=time_s, force_N=force, step=step,
                  tactile=tactile, tactile_units="raw_counts", force_steps_N=force_steps_N,
                  sensor_model="xela_uskin_4x4", notes=" ".join(said))
    trial.validate(lg.path)
    if force_log is not None:
        check_force_scale(trial, force_log)
    return trial


def partial_ramp_note(step: np.ndarray, force: np.ndarray,
                      force_steps_N: tuple[float, ...]) -> str | None:
    """A sentence for a trial whose steps reach only k of the ladder's N steps (else None).

    Such a trial is kept (a ramp stopped early, a closed-loop trial), but a force log scaled
    by 0.3 or in other units looks the same, so the importer says so rather than nothing.
    """
    k, n = int(np.max(step)) + 1, len(force_steps_N)
    if k >= n:
        return None
    return (f"force_N reaches only {k} of the {n} force steps (step {k - 1}, "
            f"{force_steps_N[k - 1]:g} N; the ladder goes up to {force_steps_N[-1]:g} N; "
            f"measured maximum {float(np.max(force)):.4g} N): a ramp stopped early, or a "
            "force log that is scaled or in other units?")


def _check_rate_matches_times(log: XelaLog, rate_hz: float, source: str) -> None:
    """A rate given for a log with a time column must agree with the column's rate."""
    assert log.time_s is not None
    if log.time_s.size < 2:
        return
    log_rate = 1.0 / float(np.median(np.diff(log.time_s)))
    if abs(rate_hz / log_rate - 1.0) > RATE_TOLERANCE:
        raise InputError(
            f"the rows are {log_rate:.4g} Hz apart by this time column (median interval), "
            f"but {source} gives {rate_hz:g} Hz, more than {RATE_TOLERANCE:.0%} off; the "
            "log's own times are used: leave the rate out, or check that these are the "
            "right logs", file=log.path, field=log.time_column, value=log_rate)


def _check_rows_pair(left: XelaLog, right: XelaLog) -> None:
    """Rows are paired by position; where both logs carry times, row i must be the same moment
    in both (within half the left log's median sample interval)."""
    if left.time_s is None or right.time_s is None or left.time_s.size < 2:
        return
    tol = 0.5 * float(np.median(np.diff(left.time_s)))
    gap = np.abs((right.time_s + right.t0_s) - (left.time_s + left.t0_s))
    bad = np.flatnonzero(gap > tol)
    if bad.size:
        i = int(bad[0])
        raise InputError(
            f"row {i + 2} is {gap[i]:.6g} s away from the left log's row {i + 2} (tolerance "
            f"{tol:.3g} s): rows are paired by position, so both logs must sample together",
            file=right.path, field=right.time_column, value=float(right.time_s[i] + right.t0_s))


def _force_from_log(path: Path, time_s: np.ndarray, force_steps_N: tuple[float, ...],
                    t0_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Force and step of each tactile sample from a force log: the force interpolated
    between rows, or, in a step-level log (a ``step`` column with at most
    ``MAX_STEP_LEVEL_ROWS`` rows per step), the row in effect at the sample.

    The force log is on the tactile logger's clock: ``t0_s`` (the left log's first timestamp)
    is subtracted from its ``time_s`` just as it was from the tactile times.
    """
    _, cols = read_numeric_csv(path, required=["time_s", "force_N"], optional=("step",))
    raw_t = cols["time_s"]
    bad = np.flatnonzero(np.diff(raw_t) <= 0)
    if bad.size:
        raise InputError(f"must be strictly increasing (row {bad[0] + 3})", file=path,
                         field="time_s", value=float(raw_t[bad[0] + 1]))
    check_seconds(path, "time_s", raw_t, steps=cols.get("step"))
    t = raw_t - t0_s
    tol = 1e-6  # s: rounding of large wall-clock stamps after subtracting t0_s
    if t[0] > time_s[0] + tol or t[-1] < time_s[-1] - tol:
        end = float(raw_t[0]) if t[0] > time_s[0] + tol else float(raw_t[-1])
        raise InputError(
            f"force log spans {t[0]:.6g}..{t[-1]:.6g} s but the tactile samples span "
            f"{time_s[0]:.6g}..{time_s[-1]:.6g} s (both relative to the left log's first "
            f"timestamp {t0_s:.6f}); the force log must cover the whole recording on the "
            "same clock as the tactile logs", file=path, field="time_s", value=end)
    # The force row in effect at each sample: the newest at or before it.
    idx = np.clip(np.searchsorted(t, time_s + tol, side="right") - 1, 0, t.size - 1)
    if "step" in cols and is_step_level(cols["step"]):
        # a row per step holds for the step (interpolating put each step's last samples
        # near the next step's force, one step ahead)
        force = cols["force_N"][idx]
    else:
        force = np.interp(time_s, t, cols["force_N"])
    lo, hi = int(idx[0]), int(idx[-1]) + 1  # rows that set a step of this recording
    _check_force_sign(path, cols["force_N"], force_steps_N, lo, hi)
    if "step" in cols:
        row_step = cols["step"]
        frac = np.flatnonzero(row_step[lo:hi] != np.round(row_step[lo:hi]))
        if frac.size:
            r = lo + int(frac[0])
            raise InputError(f"step must be an integer (row {r + 2})", file=path,
                             field="step", value=float(row_step[r]))
        row_step = row_step.astype(np.int64)
        field, shown = "step", row_step.astype(np.float64)
        _check_step_order(path, field, row_step, shown, lo, hi, len(force_steps_N))
    else:
        row_step = _steps_from_force(path, cols["force_N"], force_steps_N, lo, hi)
        field, shown = "force_N", cols["force_N"]
    step = row_step[idx]
    skipped = np.flatnonzero(np.diff(step) > 1)
    if skipped.size:
        j = int(skipped[0]) + 1
        hint = ("" if "step" in cols else "; a force that jumps past a step, e.g. from 0 N "
                "before contact, needs a step column with each row's commanded step")
        raise InputError(f"step {int(step[j - 1]) + 1} is shorter than one tactile sample "
                         f"(sample {j} at {time_s[j]:.6g} s jumps to step {int(step[j])}; "
                         f"row {int(idx[j]) + 2}){hint}", file=path, field=field,
                         value=float(shown[idx[j]]))
    return force, step


def _steps_from_force(path: Path, force: np.ndarray, force_steps_N: tuple[float, ...],
                      lo: int, hi: int) -> np.ndarray:
    """The step of force rows lo..hi-1 (the rows in effect during the recording).

    A row's step is the number of midpoints ``(f_k + f_k+1) / 2`` between commanded steps
    that lie below the running maximum of the measured force from row lo on. So noise or
    settling of less than half a gap, overshoot above the top step (which stays the top
    step), an uneven ladder and a release (the maximum holds) all give the commanded step,
    and the step never goes down. Row lo must be in step 0, and some row must pass step 1's
    midpoint (a force that never does is in other units, or not this ladder's). Rows outside
    lo..hi-1 are unused and get step 0.
    """
    steps = np.asarray(force_steps_N, dtype=np.float64)
    mids = np.sort((steps[:-1] + steps[1:]) / 2)
    row_step = np.zeros(force.size, dtype=np.int64)
    top = lo + int(np.argmax(force[lo:hi]))
    if mids.size and force[top] <= mids[0]:
        raise InputError(
            f"never reaches step 1: the largest force while the tactile logs record is "
            f"{force[top]:.6g} N (row {top + 2}), not above {mids[0]:.6g} N, halfway from step "
            f"0 ({steps[0]:g} N) to step 1 ({steps[1]:g} N) of the force steps "
            f"{list(force_steps_N)}: a force in other units (kN, or an unconverted sensor "
            "reading), the wrong force log, or other force steps?", file=path,
            field="force_N", value=float(force[top]))
    running = np.maximum.accumulate(force[lo:hi])
    row_step[lo:hi] = np.searchsorted(mids, running, side="left")  # midpoints < maximum
    if row_step[lo] != 0:
        raise InputError(f"the recording must start in step 0, but the force in effect at "
                         f"its first sample (row {lo + 2}) is above {mids[0]:.6g} N, "
                         f"halfway to step 1 (steps {list(force_steps_N)})", file=path,
                         field="force_N", value=float(force[lo]))
    return row_step


def _check_force_sign(path: Path, force: np.ndarray, force_steps_N: tuple[float, ...],
                      lo: int, hi: int) -> None:
    """Refuse a force that is negative over rows lo..hi-1 (the rows in effect during the
    recording): negative throughout, or never reaching step 1's midpoint above zero while
    going further below zero. A grip force is positive; a load cell that reports compression
    as negative (a common convention) gives such a log, which would otherwise import as a
    one-step trial, or with negative force features."""
    seg = force[lo:hi]
    low = lo + int(np.argmin(seg))
    fmin, fmax = float(force[low]), float(np.max(seg))
    steps = np.asarray(force_steps_N, dtype=np.float64)
    reach = float((steps[0] + steps[1]) / 2) if steps.size > 1 else 0.0
    if fmin < 0 and -fmin > fmax and (fmax <= 0 or fmax <= reach):
        what = ("is negative throughout the recording" if fmax <= 0 else
                f"never rises above {reach:g} N (halfway to step 1) but falls to {fmin:.6g} N")
        raise InputError(
            f"{what}: from {fmax:.6g} N down to {fmin:.6g} N (row {low + 2}) while the tactile "
            "logs record; a grip force is positive: a load cell that reports compression as "
            "negative? negate force_N (multiply the column by -1)", file=path,
            field="force_N", value=fmin)


def _check_step_order(path: Path, field: str, row_step: np.ndarray, shown: np.ndarray,
                      lo: int, hi: int, n_steps: int) -> None:
    """Rows lo..hi-1 must start at step 0 and go up one step at a time."""
    seg = row_step[lo:hi]
    if seg[0] != 0:
        raise InputError(f"the recording must start in step 0 but starts in step {seg[0]} "
                         f"(row {lo + 2})", file=path, field=field, value=float(shown[lo]))
    jump = np.flatnonzero((np.diff(seg) != 0) & (np.diff(seg) != 1))
    if jump.size:
        r = lo + int(jump[0]) + 1
        raise InputError(f"steps must be contiguous and in order: step {row_step[r - 1]} is "
                         f"followed by step {row_step[r]} (row {r + 2})", file=path,
                         field=field, value=float(shown[r]))
    if seg.max() >= n_steps:
        r = lo + int(np.argmax(seg))
        raise InputError(f"more steps than force_steps_N ({n_steps}) (row {r + 2})",
                         file=path, field=field, value=float(shown[r]))

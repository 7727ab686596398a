"""Reading numeric CSV tables with errors that name the file, row, column and value."""

from __future__ import annotations

import array
import codecs
import csv
import io
import math
import re
from pathlib import Path

import numpy as np

from graspstate.errors import InputError


def _decode_utf8(data: bytes, path: Path) -> str:
    """``data`` decoded as UTF-8 with a leading byte-order mark dropped; a byte that is not
    UTF-8 is an :class:`InputError` naming the file, the byte offset and the byte."""
    skip = len(codecs.BOM_UTF8) if data.startswith(codecs.BOM_UTF8) else 0
    try:
        return data[skip:].decode("utf-8")
    except UnicodeDecodeError as exc:
        offset = skip + exc.start
        raise InputError(f"not UTF-8 text (byte 0x{data[offset]:02x}: {exc.reason}); "
                         "save the file as UTF-8", file=path, field="byte_offset",
                         value=offset) from None


def read_text(path: str | Path) -> str:
    """A text file's contents, decoded as UTF-8 (a leading byte-order mark is dropped).

    Unreadable files and bytes that are not UTF-8 raise :class:`InputError` naming the file
    and, for a decode error, the byte offset and the offending byte.
    """
    path = Path(path)
    try:
        data = path.read_bytes()
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", file=path) from exc
    return _decode_utf8(data, path)


def read_csv_header(path: str | Path) -> list[str] | None:
    """The first row of a CSV file (``None`` if the file is empty), reading only that line.

    Decoded like :func:`read_text` (UTF-8, a leading byte-order mark dropped, the same
    errors for an unreadable file or a non-UTF-8 byte in the header line).
    """
    path = Path(path)
    try:
        with open(path, "rb") as fh:
            data = fh.readline()
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", file=path) from exc
    return next(csv.reader(io.StringIO(_decode_utf8(data, path), newline="")), None)


def check_separator(path: str | Path, header: list[str]) -> None:
    """A header of one cell holding ``;`` or a tab is a file separated by that character
    (Excel saves ``;``-separated CSV, with decimal commas, in many locales): an InputError
    saying so, rather than every column reported missing."""
    if len(header) > 2 or (len(header) == 2 and header[1].strip()):
        return
    for sep in (";", "\t"):
        if sep in header[0]:
            raise InputError("columns are separated by this character, not by commas (Excel in "
                             "a locale with decimal commas?); save the file comma-separated "
                             "with '.' as the decimal point", file=path, field="separator",
                             value=sep)


_DECIMAL_COMMA = re.compile(r"\s*[-+]?\d+,\d+\s*")


def read_numeric_csv(path: str | Path, *, required: list[str] | None = None,
                     optional: tuple[str, ...] = (), exact: bool = True
                     ) -> tuple[list[str], dict[str, np.ndarray]]:
    """Read a headed CSV of numbers into float64 columns.

    ``required`` columns must all be present; with ``exact`` any other column (other than
    ``optional`` ones) is an error. Empty files, short or long rows, non-numbers and
    NaN/inf are errors naming the row (1-based, header is row 1) and the column. Blank lines
    may end the file but not sit between data rows, so row i of the columns is line i + 2.
    The last row must end with a line end: without one the file may have been cut off
    inside its last value (a copy or a logger stopped), which would still parse as a number.
    """
    path = Path(path)
    text = read_text(path)
    if not text.strip():
        raise InputError("file is empty", file=path)
    reader = csv.reader(io.StringIO(text, newline=""))
    try:
        header = next(reader)
    except StopIteration:
        raise InputError("file is empty", file=path) from None
    header = [h.strip() for h in header]
    check_separator(path, header)
    dup = {h for h in header if h and header.count(h) > 1}
    if dup:
        raise InputError("duplicate column", file=path, field=sorted(dup)[0])
    if required is not None:
        missing = [c for c in required if c not in header]
        if missing:
            raise InputError(f"missing column ({len(missing)} missing)", file=path,
                             field=missing[0])
        if exact:
            extra = [(i, c) for i, c in enumerate(header)
                     if c not in required and c not in optional]
            if extra and not extra[0][1]:
                raise InputError("unnamed column (a pandas index, or a comma at the end of "
                                 "every line?); remove it", file=path,
                                 field=f"column {extra[0][0] + 1}")
            if extra:
                raise InputError("unexpected column", file=path, field=extra[0][1])
    flat = array.array("d")  # row after row: 8 bytes a value, not a Python float each
    blank = None  # callers name rows by position (index + 2): a gap would shift them
    for line_no, row in enumerate(reader, start=2):
        if not row or all(not c.strip() for c in row):
            blank = line_no if blank is None else blank
            continue
        if blank is not None:
            raise InputError(f"blank line {blank} between data rows (row numbers would not "
                             "match the file); remove it", file=path, field="row", value=blank)
        if len(row) != len(header):
            hint = (" (decimal commas or thousands separators split a value in two?)"
                    if len(row) > len(header) else "")
            raise InputError(f"row {line_no} has {len(row)} values, header has "
                             f"{len(header)}{hint}", file=path, field="row", value=line_no)
        values = []
        for name, cell in zip(header, row, strict=True):
            try:
                v = float(cell)
            except ValueError:
                hint = "; a decimal comma? write '.'" if _DECIMAL_COMMA.fullmatch(cell) else ""
                raise InputError(f"not a number (row {line_no}){hint}", file=path, field=name,
                                 value=cell) from None
            if not math.isfinite(v):
                raise InputError(f"non-finite value (row {line_no})", file=path,
                                 field=name, value=cell)
            values.append(v)
        flat.extend(values)
    if not flat:
        raise InputError("file has a header but no data rows", file=path)
    last_line = text[max(text.rfind("\n"), text.rfind("\r")) + 1:]
    if blank is None and last_line.strip():  # the last data row has no line end
        raise InputError(f"row {line_no} has no line end: the file ends mid-row (cut off "
                         "while copying or logging?); if the row is complete, end the file "
                         "with a newline", file=path, field="row", value=line_no)
    table = np.frombuffer(flat, dtype=np.float64).reshape(-1, len(header))
    return header, {name: table[:, i] for i, name in enumerate(header)}


# Tactile loggers and force sensors sample at tens to a few hundred hertz; a median sample
# interval outside this range means the time column is not in seconds (ROS stamps in ns, a
# logger's ms).
PLAUSIBLE_INTERVAL_S = (1e-4, 1.0)
# One grasp (a 14-step ramp) lasts seconds to a minute or two. Longer than this, the column
# is not in seconds either: at 1 kHz a millisecond column has a median interval of exactly 1.
MAX_SPAN_S = 3600.0


# A log with one row (or two) per force step is step-level: its rows are a step apart, up to
# this long, and a millisecond column cannot look like one (at 1 row per step its interval
# would be a step's duration in ms, >= 100 for any real ramp).
MAX_STEP_ROW_INTERVAL_S = 60.0
MAX_STEP_LEVEL_ROWS = 2


def is_step_level(steps: np.ndarray) -> bool:
    """A log with at most :data:`MAX_STEP_LEVEL_ROWS` rows per step (in the median): one
    value per force step, not a sampled signal."""
    _, per_step = np.unique(np.asarray(steps), return_counts=True)
    return bool(per_step.size) and float(np.median(per_step)) <= MAX_STEP_LEVEL_ROWS


def check_seconds(path: str | Path, column: str, times: np.ndarray,
                  steps: np.ndarray | None = None) -> None:
    """Refuse a time column whose median sample interval is not a plausible number of
    seconds, or that spans more than :data:`MAX_SPAN_S` (an hour).

    ``steps`` (the file's step index per row, if it has one): a step-level log, at most
    :data:`MAX_STEP_LEVEL_ROWS` rows per step in the median, may have rows up to
    :data:`MAX_STEP_ROW_INTERVAL_S` apart (a force step lasting more than a second).
    """
    if times.size < 2:
        return
    dt = float(np.median(np.diff(times)))
    low, high = PLAUSIBLE_INTERVAL_S
    if steps is not None and high < dt <= MAX_STEP_ROW_INTERVAL_S and is_step_level(steps):
        high = MAX_STEP_ROW_INTERVAL_S
    if not low <= dt <= high:
        raise InputError(f"median sample interval {dt:.6g}, expected seconds between {low:g} "
                         f"and {high:g} (a time in milliseconds or nanoseconds? convert it to "
                         "seconds)", file=path, field=column, value=dt)
    span = float(times[-1] - times[0])
    if span > MAX_SPAN_S:
        raise InputError(f"the rows span {span:.6g}, longer than an hour for one grasp (a time "
                         "in milliseconds? convert it to seconds)", file=path, field=column,
                         value=float(times[-1]))

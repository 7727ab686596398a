"""Reading numeric CSV tables with errors that name the file, row, column and value."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import numpy as np

from graspstate.errors import InputError


def read_numeric_csv(path: str | Path, *, required: list[str] | None = None,
                     optional: tuple[str, ...] = (), exact: bool = True
                     ) -> tuple[list[str], dict[str, np.ndarray]]:
    """Read a headed CSV of numbers into float64 columns.

    ``required`` columns must all be present; with ``exact`` any other column (other than
    ``optional`` ones) is an error. Empty files, short or long rows, non-numbers and
    NaN/inf are errors naming the row (1-based, header is row 1) and the column.
    """
    path = Path(path)
    try:
        fh = open(path, newline="", encoding="utf-8")  # noqa: SIM115
    except OSError as exc:
        raise InputError(f"cannot read: {exc.strerror}", file=path) from exc
    with fh:
        if not fh.read(4096).strip() and not fh.read(1):
            raise InputError("file is empty", file=path)
        fh.seek(0)
        reader = csv.reader(fh)
        try:
            header = next(reader)
        except StopIteration:
            raise InputError("file is empty", file=path) from None
        header = [h.strip() for h in header]
        if header and header[0].startswith("\ufeff"):
            header[0] = header[0][1:]
        dup = {h for h in header if header.count(h) > 1}
        if dup:
            raise InputError("duplicate column", file=path, field=sorted(dup)[0])
        if required is not None:
            missing = [c for c in required if c not in header]
            if missing:
                raise InputError(f"missing column ({len(missing)} missing)", file=path,
                                 field=missing[0])
            if exact:
                extra = [c for c in header if c not in required and c not in optional]
                if extra:
                    raise InputError("unexpected column", file=path, field=extra[0])
        rows: list[list[float]] = []
        for line_no, row in enumerate(reader, start=2):
            if not row or all(not c.strip() for c in row):
                continue
            if len(row) != len(header):
                raise InputError(f"row {line_no} has {len(row)} values, header has "
                                 f"{len(header)}", file=path, field="row", value=line_no)
            values = []
            for name, cell in zip(header, row, strict=True):
                try:
                    v = float(cell)
                except ValueError:
                    raise InputError(f"not a number (row {line_no})", file=path, field=name,
                                     value=cell) from None
                if not math.isfinite(v):
                    raise InputError(f"non-finite value (row {line_no})", file=path,
                                     field=name, value=cell)
                values.append(v)
            rows.append(values)
    if not rows:
        raise InputError("file has a header but no data rows", file=path)
    table = np.asarray(rows, dtype=np.float64)
    return header, {name: table[:, i] for i, name in enumerate(header)}

"""Errors that name what was wrong: the file, the field and the value."""

from __future__ import annotations

from pathlib import Path
from typing import Any


class GraspstateError(Exception):
    """Base class of every error graspstate raises on purpose."""


class InputError(GraspstateError, ValueError):
    """Bad input: a one-line message naming file, field and value.

    ``str(err)`` is ``"<file>: <field>=<value>: <reason>"`` (parts that do not apply are
    left out), which the CLI prints as ``error: ...`` and exits with code 2.
    """

    def __init__(
        self,
        reason: str,
        *,
        file: str | Path | None = None,
        field: str | None = None,
        value: Any = None,
        has_value: bool | None = None,
    ) -> None:
        self.reason = reason
        self.file = None if file is None else str(file)
        self.field = field
        self.value = value
        show_value = has_value if has_value is not None else value is not None
        parts: list[str] = []
        if self.file is not None:
            parts.append(self.file)
        if field is not None:
            parts.append(f"{field}={_short(value)}" if show_value else field)
        elif show_value:
            parts.append(_short(value))
        parts.append(reason)
        super().__init__(": ".join(parts))


class RunError(GraspstateError):
    """A run that cannot go on for a reason other than bad input (every supervisor request
    failed, say): the CLI prints ``error: ...`` and exits with code 1."""


class FormatVersionError(GraspstateError):
    """A saved file was written by an incompatible format version."""


def _short(value: Any, limit: int = 80) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."

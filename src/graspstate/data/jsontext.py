"""Reading JSON that a person may have edited: a key given twice in one object is refused.

Python's :mod:`json` silently keeps the last of repeated keys. In a hand-edited annotation,
trial or hyperparameter file that hides an edit: two ``t_grasp_s`` values, and the file means
whichever came second. :func:`loads_unique_keys` raises :class:`RepeatedKeyError` instead,
which the readers turn into an error naming the file, the key and both values.
"""

from __future__ import annotations

import json
from typing import Any


class RepeatedKeyError(ValueError):
    """A JSON object gives one key twice; ``key``, ``first`` and ``second`` say which."""

    def __init__(self, key: str, first: Any, second: Any) -> None:
        self.key = key
        self.first = first
        self.second = second
        super().__init__(f"given twice in one JSON object ({_short(first)} and "
                         f"{_short(second)}); keep one")


def _short(value: Any, limit: int = 40) -> str:
    text = json.dumps(value, ensure_ascii=False)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _unique_keys(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise RepeatedKeyError(key, out[key], value)
        out[key] = value
    return out


def loads_unique_keys(text: str) -> Any:
    """``json.loads(text)``, except that a repeated key raises :class:`RepeatedKeyError`
    (malformed text still raises :class:`json.JSONDecodeError`)."""
    return json.loads(text, object_pairs_hook=_unique_keys)

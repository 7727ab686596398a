"""Force ladders: the commanded force steps of a ramp (``Trial.force_steps_N``).

A ramp stopped below the top has a prefix of its ladder; two ladders that are not prefixes
of one another (another step size, another start) are different ladders.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

#: relative tolerance of a rung: a ladder logged in float32 (0.10000000149 N) is the same
#: ladder
LADDER_RTOL = 1e-6


def same_ladder(a: Sequence[float], b: Sequence[float]) -> bool:
    return len(a) == len(b) and all(math.isclose(x, y, rel_tol=LADDER_RTOL, abs_tol=1e-12)
                                    for x, y in zip(a, b, strict=True))


def is_ladder_prefix(short: Sequence[float], long: Sequence[float]) -> bool:
    """``short`` is the first ``len(short)`` steps of ``long`` (a ladder cut at a maximum)."""
    return len(short) <= len(long) and same_ladder(short, long[:len(short)])


def merge_ladders(ladders: Sequence[Sequence[float]]) -> tuple[float, ...] | None:
    """The longest of ``ladders`` when every other is a prefix of it (a ramp stopped below
    the top), None for no ladder; ValueError naming two that disagree."""
    longest: tuple[float, ...] | None = None
    for ladder in sorted((tuple(map(float, x)) for x in ladders), key=len):
        if longest is not None and not is_ladder_prefix(longest, ladder):
            raise ValueError(f"{ladder_text(longest)} and {ladder_text(ladder)} differ")
        longest = ladder
    return longest


def ladder_text(ladder: Sequence[float]) -> str:
    """``[0.1, 0.2, 0.3] N``."""
    return f"[{', '.join(f'{f:.7g}' for f in ladder)}] N"

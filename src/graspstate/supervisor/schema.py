"""The supervisor's answer: JSON ``{reasoning, t_grasp, t_deform}`` and its validation.

Times are strings ``MM:SS.s`` (one to three decimals), the format burned into every frame of
the composite video, so a model copies what it reads instead of converting units. A valid
answer satisfies ``0 <= t_grasp <= t_deform <= duration``; a time at most
``END_TOLERANCE_S`` past the end (the overlay's rounding) is clamped to the duration.
``reasoning`` comes first so a model explains before it commits to the times.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError, field_validator

from graspstate.data.jsontext import RepeatedKeyError, loads_unique_keys

SCHEMA_VERSION = "label-1"
TIME_PATTERN = re.compile(r"^(\d{1,3}):([0-5]\d(?:\.\d{1,3})?)$")
END_TOLERANCE_S = 0.05
TIME_DESCRIPTION = "time as MM:SS.s read from the frame header, e.g. 00:03.4"

LABEL_JSON_SCHEMA: dict[str, Any] = {
    "type": "object",
    "properties": {
        "reasoning": {"type": "string",
                      "description": "what is visible at the two moments, briefly"},
        "t_grasp": {"type": "string", "description": f"grasp completion {TIME_DESCRIPTION}"},
        "t_deform": {"type": "string",
                     "description": f"deformation onset {TIME_DESCRIPTION}"},
    },
    "required": ["reasoning", "t_grasp", "t_deform"],
    "additionalProperties": False,
}


class LabelError(ValueError):
    """The answer cannot be used; ``str(err)`` is fed back to the model on retry."""


def parse_mmss(text: str) -> float:
    """``MM:SS.s`` to seconds; raises :class:`ValueError` on any other form."""
    m = TIME_PATTERN.fullmatch(text.strip())
    if m is None:
        raise ValueError(f"{text!r} is not MM:SS.s")
    return int(m.group(1)) * 60 + float(m.group(2))


class LabelAnswer(BaseModel):
    """The JSON object the model must return (extra keys are an error)."""

    model_config = ConfigDict(extra="forbid", str_strip_whitespace=True)
    reasoning: str
    t_grasp: str
    t_deform: str

    @field_validator("t_grasp", "t_deform")
    @classmethod
    def _is_time(cls, v: str) -> str:
        parse_mmss(v)
        return v


@dataclass(frozen=True)
class ParsedLabel:
    t_grasp_s: float
    t_deform_s: float
    reasoning: str


def _strip_fences(text: str) -> str:
    s = text.strip()
    m = re.fullmatch(r"```(?:json)?\s*(.*?)\s*```", s, flags=re.DOTALL)
    return m.group(1) if m else s


def parse_label(text: str, duration_s: float) -> ParsedLabel:
    """Validate a raw answer against the schema and the video; raise :class:`LabelError`."""
    if not text or not text.strip():
        raise LabelError("the answer was empty; return the JSON object")
    try:
        obj = loads_unique_keys(_strip_fences(text))
    except json.JSONDecodeError as exc:
        raise LabelError(f"the answer is not valid JSON ({exc.msg} at character {exc.pos})"
                         ) from exc
    except RepeatedKeyError as exc:
        raise LabelError(f"the answer gives {exc.key!r} twice ({exc.first!r} and "
                         f"{exc.second!r}); give each field once") from None
    try:
        ans = LabelAnswer.model_validate(obj)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first["loc"]) or "answer"
        raise LabelError(f"field {where}: {first['msg']}") from exc
    t_grasp, t_deform = parse_mmss(ans.t_grasp), parse_mmss(ans.t_deform)
    limit = duration_s + END_TOLERANCE_S
    for name, t in (("t_grasp", t_grasp), ("t_deform", t_deform)):
        if t > limit:
            raise LabelError(f"{name}={getattr(ans, name)} is after the end of the video "
                             f"({duration_s:.2f} s)")
    if t_deform < t_grasp:  # as answered: the clamp below must not hide the wrong order
        raise LabelError(f"t_deform={ans.t_deform} is before t_grasp={ans.t_grasp}; "
                         "deformation cannot start before the grasp is complete")
    return ParsedLabel(min(t_grasp, duration_s), min(t_deform, duration_s), ans.reasoning)

"""The trial: one force ramp on one object, with its samples, video and annotations.

Array layout (one name for one thing across the package):

- ``time_s`` (N,) float64, seconds from trial start, strictly increasing, same clock as
  the camera's frame times;
- ``force_N`` (N,) float64, measured grip force;
- ``step`` (N,) int64, force-step index, 0..K-1 contiguous and in order (K <= number of
  force steps; a ramp trial has all of them, a closed-loop trial stops early);
- ``tactile`` (N, 2, 16, 3) float64: sample x fingertip (``left``, ``right``) x taxel
  (XELA numbering: taxel 1 top-left, row by row) x axis (x, y, z; z is the push direction).
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Literal

import numpy as np

from graspstate.data.atomic import json_default
from graspstate.errors import InputError

FINGERS: tuple[str, str] = ("left", "right")
N_TAXELS = 16
AXES: tuple[str, str, str] = ("x", "y", "z")
TACTILE_UNITS: tuple[str, str] = ("raw_counts", "displacement")
DEFAULT_FORCE_STEPS_N: tuple[float, ...] = tuple(round(0.1 * k, 1) for k in range(1, 15))
DEFAULT_SENSOR_MODEL = "xela_uskin_4x4"
HUMAN = "human"
NAME_PATTERN = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,127}$")

TactileUnits = Literal["raw_counts", "displacement"]


def utc_now_iso() -> str:
    """Current UTC time as an ISO 8601 string with microseconds (sortable)."""
    return datetime.now(UTC).isoformat(timespec="microseconds")


def is_closed_loop(trial: Trial) -> bool:
    """A run recorded by the controller (``graspstate control`` / ``evaluate stability``:
    ``extra["control"]`` holds its record). Training, evaluation and tuning leave these out
    of a dataset's trials."""
    return isinstance(trial.extra.get("control"), dict)


def created_at_time(value: Any) -> datetime | None:
    """``created_at`` as an aware datetime, or None unless it is ISO 8601 with a UTC offset."""
    try:
        when = datetime.fromisoformat(value) if isinstance(value, str) else None
    except ValueError:
        return None
    return when if when is not None and when.tzinfo is not None else None


def creation_order(annotation: Annotation) -> tuple[bool, datetime, str]:
    """Order annotations by the moment ``created_at`` names, whatever its offset or spelling
    (``Z``, ``+09:00``, with or without microseconds); unreadable ones (old files) first."""
    when = created_at_time(annotation.created_at)
    return (when is not None, when or datetime.min.replace(tzinfo=UTC), annotation.created_at)


@dataclass(frozen=True)
class Annotation:
    """Two marked times on a trial's video and who marked them.

    ``source`` is ``"human"`` or ``"supervisor:<backend>:<model>"``.
    """

    t_grasp_s: float
    t_deform_s: float
    source: str
    author: str
    created_at: str = field(default_factory=utc_now_iso)
    reasoning: str | None = None
    meta: dict[str, Any] | None = None
    """How a machine label was made (e.g. prompt version, shots, reference trial ids)."""

    @property
    def is_human(self) -> bool:
        return self.source == HUMAN

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "t_grasp_s": float(self.t_grasp_s),
            "t_deform_s": float(self.t_deform_s),
            "source": self.source,
            "author": self.author,
            "created_at": self.created_at,
        }
        if self.reasoning is not None:
            out["reasoning"] = self.reasoning
        if self.meta is not None:
            out["meta"] = self.meta
        return out

    @classmethod
    def from_json(cls, obj: Any, *, file: str | Path | None = None) -> Annotation:
        if not isinstance(obj, dict):
            raise InputError("an annotation must be a JSON object", file=file,
                             field="annotation", value=obj)
        for key in ("t_grasp_s", "t_deform_s", "source", "author", "created_at"):
            if key not in obj:
                raise InputError("missing field", file=file, field=f"annotation.{key}")
        t_grasp = _finite_float(obj["t_grasp_s"], file, "annotation.t_grasp_s")
        t_deform = _finite_float(obj["t_deform_s"], file, "annotation.t_deform_s")
        ann = cls(t_grasp, t_deform, obj["source"], str(obj["author"]),
                  str(obj["created_at"]), obj.get("reasoning"), obj.get("meta"))
        return check_annotation_fields(ann, file)


def check_extra_json(trial: Trial, file: str | Path | None = None) -> None:
    """``trial.extra`` can be written as JSON (NumPy values count as numbers): checked by the
    store before it writes, naming the trial, rather than failing inside the write. (Not in
    :meth:`Trial.validate`: encoding a closed-loop run's record took a controller's ramp
    tens of microseconds per step.)"""
    _check_json(trial.extra, file if file is not None else f"{trial.object}/{trial.trial_id}",
                "extra")


def _check_json(value: Any, file: str | Path | None, field: str) -> None:
    try:
        json.dumps(value, default=json_default)
    except (TypeError, ValueError) as exc:
        raise InputError(f"cannot be written as JSON ({exc})", file=file, field=field) from None


def check_annotation_fields(ann: Annotation, file: str | Path | None = None) -> Annotation:
    """``source`` is ``human`` or ``supervisor:<backend>:<model>``, ``reasoning`` a string or
    None, ``meta`` a dict or None: what :meth:`Annotation.from_json` reads back, checked
    before an annotation is written too (one that fails it would make its trial unreadable)."""
    source = ann.source
    if not isinstance(source, str) or not (
        source == HUMAN or re.fullmatch(r"supervisor:[^:]+:.+", source)
    ):
        raise InputError("source must be 'human' or 'supervisor:<backend>:<model>'",
                         file=file, field="annotation.source", value=source)
    if ann.reasoning is not None and not isinstance(ann.reasoning, str):
        raise InputError("must be a string", file=file, field="annotation.reasoning",
                         value=ann.reasoning)
    if ann.meta is not None and not isinstance(ann.meta, dict):
        raise InputError("must be a JSON object", file=file, field="annotation.meta",
                         value=ann.meta)
    if ann.meta is not None:
        _check_json(ann.meta, file, "annotation.meta")
    return ann


def _finite_float(value: Any, file: str | Path | None, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError("must be a number", file=file, field=name, value=value,
                         has_value=True)
    out = float(value)
    if not np.isfinite(out):
        raise InputError("must be finite", file=file, field=name, value=value)
    return out


@dataclass
class Trial:
    """One grasp trial. Construct, then :meth:`validate` (the store always does)."""

    object: str
    trial_id: str
    time_s: np.ndarray
    force_N: np.ndarray
    step: np.ndarray
    tactile: np.ndarray
    tactile_units: TactileUnits = "raw_counts"
    force_steps_N: tuple[float, ...] = DEFAULT_FORCE_STEPS_N
    sensor_model: str = DEFAULT_SENSOR_MODEL
    notes: str = ""
    annotations: list[Annotation] = field(default_factory=list)
    camera_path: Path | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.time_s = np.asarray(self.time_s, dtype=np.float64)
        self.force_N = np.asarray(self.force_N, dtype=np.float64)
        self.step = np.asarray(self.step, dtype=np.int64)
        self.tactile = np.asarray(self.tactile, dtype=np.float64)
        self.force_steps_N = tuple(float(f) for f in self.force_steps_N)
        if self.camera_path is not None:
            self.camera_path = Path(self.camera_path)

    # ----------------------------------------------------------------- labels
    @property
    def n_samples(self) -> int:
        return int(self.time_s.shape[0])

    @property
    def n_steps(self) -> int:
        return int(self.step[-1]) + 1 if self.step.size else 0

    @property
    def duration_s(self) -> float:
        return float(self.time_s[-1]) if self.time_s.size else 0.0

    @property
    def human_annotation(self) -> Annotation | None:
        humans = [a for a in self.annotations if a.is_human]
        return max(humans, key=creation_order) if humans else None

    @property
    def active_annotation(self) -> Annotation | None:
        """The human annotation if there is one, else the newest supervisor annotation."""
        human = self.human_annotation
        if human is not None:
            return human
        machine = [a for a in self.annotations if not a.is_human]
        return max(machine, key=creation_order) if machine else None

    @property
    def ground_truth(self) -> dict[str, Any] | None:
        """Physical ground truth kept by the simulator (``extra["ground_truth"]``), if any."""
        gt = self.extra.get("ground_truth")
        return gt if isinstance(gt, dict) else None

    def with_annotations(self, annotations: list[Annotation]) -> Trial:
        return replace(self, annotations=list(annotations))

    # ------------------------------------------------------------- validation
    def validate(self, file: str | Path | None = None, *, first_row: int | None = None
                 ) -> Trial:
        """Check every invariant; raise :class:`InputError` naming file, field and value.

        Errors name a sample by its index, or with ``first_row`` (the line of sample 0 in a
        table the trial was read from) by its row in that file.
        """
        where = file if file is not None else f"{self.object}/{self.trial_id}"

        def at(i: int) -> str:
            return f"sample {i}" if first_row is None else f"row {i + first_row}"

        check_name(self.object, where, "object")
        check_name(self.trial_id, where, "trial_id")
        if self.tactile_units not in TACTILE_UNITS:
            raise InputError(f"must be one of {list(TACTILE_UNITS)}", file=where,
                             field="tactile_units", value=self.tactile_units)
        if len(self.force_steps_N) == 0:
            raise InputError("needs at least one force step", file=where,
                             field="force_steps_N", value=list(self.force_steps_N))
        fs = np.asarray(self.force_steps_N)
        if not np.all(np.isfinite(fs)) or np.any(np.diff(fs) <= 0) or fs[0] <= 0:
            raise InputError("must be positive, finite and strictly increasing", file=where,
                             field="force_steps_N", value=list(self.force_steps_N))
        n = self.time_s.shape[0]
        if n == 0:
            raise InputError("trial has no samples", file=where, field="time_s", value=0)
        for name, arr, shape in (
            ("time_s", self.time_s, (n,)),
            ("force_N", self.force_N, (n,)),
            ("step", self.step, (n,)),
            ("tactile", self.tactile, (n, 2, N_TAXELS, 3)),
        ):
            if arr.shape != shape:
                raise InputError(f"expected shape {shape}", file=where, field=name,
                                 value=arr.shape)
        for name, arr in (("time_s", self.time_s), ("force_N", self.force_N)):
            bad = np.flatnonzero(~np.isfinite(arr))
            if bad.size:
                raise InputError(f"non-finite value at {at(bad[0])}", file=where,
                                 field=name, value=float(arr[bad[0]]))
        bad_tac = np.argwhere(~np.isfinite(self.tactile))
        if bad_tac.size:
            i, f, t, a = (int(v) for v in bad_tac[0])
            raise InputError(f"non-finite value at {at(i)}", file=where,
                             field=f"{FINGERS[f]}_txl{t + 1}_{AXES[a]}",
                             value=float(self.tactile[i, f, t, a]))
        if self.time_s[0] < 0:
            raise InputError("times start at 0 or later", file=where, field="time_s",
                             value=float(self.time_s[0]))
        dt = np.diff(self.time_s)
        bad = np.flatnonzero(dt <= 0)
        if bad.size:
            raise InputError(f"must be strictly increasing ({at(bad[0] + 1)})", file=where,
                             field="time_s", value=float(self.time_s[bad[0] + 1]))
        if self.step[0] != 0:
            raise InputError("steps must start at 0", file=where, field="step",
                             value=int(self.step[0]))
        ds = np.diff(self.step)
        bad = np.flatnonzero((ds != 0) & (ds != 1))
        if bad.size:
            raise InputError(f"steps must be 0..K-1 in order ({at(bad[0] + 1)})",
                             file=where, field="step", value=int(self.step[bad[0] + 1]))
        if self.step[-1] >= len(self.force_steps_N):
            raise InputError(f"more steps than force_steps_N ({len(self.force_steps_N)})",
                             file=where, field="step", value=int(self.step[-1]))
        if not isinstance(self.extra, dict):
            raise InputError("must be a JSON object (a dict)", file=where, field="extra",
                             value=type(self.extra).__name__)
        for ann in self.annotations:
            check_annotation_fields(ann, where)
            check_annotation_times(ann.t_grasp_s, ann.t_deform_s, self.duration_s, where)
        return self


#: the settled force over the commanded one (median over the steps in contact) outside
#: these is not a force in newtons on this ladder
FORCE_RATIO_LIMITS = (0.55, 1.8)
#: a step is in contact when its settled force is at least this share of its command
CONTACT_FORCE_SHARE = 0.2
#: fewer steps in contact than this: too little to judge the force's scale
MIN_CONTACT_STEPS = 2


def step_last_indices(step: np.ndarray) -> np.ndarray:
    """Index of the last sample of each step 0..K-1 (steps are contiguous and in order)."""
    step = np.asarray(step)
    if step.size == 0:
        return np.zeros(0, dtype=np.intp)
    return np.append(np.flatnonzero(step[1:] != step[:-1]), step.size - 1)


def check_force_scale(trial: Trial, file: str | Path | None) -> None:
    """An :class:`InputError` naming ``force_N`` when the measured force cannot be the
    commanded ladder's in newtons: over the steps in contact (settled force, the step's last
    sample, at least :data:`CONTACT_FORCE_SHARE` of the command in size; a gripper may read
    0 N before it touches), the median of settled force over commanded step lies outside
    :data:`FORCE_RATIO_LIMITS`. A force in mN reads 1000 times the ladder, a ramp of 0.2 N
    steps stored with the default 0.1 N ladder twice, a load cell reporting compression as
    negative below 0; all trained and evaluated as if right, and only the controller then
    went wrong. Fewer than :data:`MIN_CONTACT_STEPS` steps in contact are not judged."""
    step = np.asarray(trial.step)
    ends = step_last_indices(step)
    commanded = np.asarray(trial.force_steps_N, dtype=np.float64)[step[ends]]
    settled = np.asarray(trial.force_N, dtype=np.float64)[ends]
    contact = np.abs(settled) >= CONTACT_FORCE_SHARE * commanded
    if int(contact.sum()) < MIN_CONTACT_STEPS:
        return
    k = step[ends][contact]
    measured = settled[contact]
    ratio = float(np.median(measured / commanded[contact]))
    low, high = FORCE_RATIO_LIMITS
    if low <= ratio <= high:
        return
    hint = ("; in mN? divide by 1000" if 300 <= ratio <= 3000 else
            "; another ladder than force_steps_N?" if 0 < ratio < 10 else
            "; negative: a load cell reporting compression below 0? negate force_N"
            if ratio < 0 else "")
    raise InputError(f"the settled force of the {k.size} steps in contact ({int(k[0])}.."
                     f"{int(k[-1])}) is {ratio:.3g} times their commanded force_steps_N "
                     f"(median; "
                     f"{low:.2g}..{high:g} expected){hint}: force_N must be in newtons, on "
                     "this ramp's ladder", file=file, field="force_N",
                     value=float(np.median(measured)))


def check_name(name: Any, file: str | Path | None, field_name: str) -> None:
    if not isinstance(name, str) or not NAME_PATTERN.fullmatch(name):
        raise InputError("must be 1-128 characters of letters, digits, '.', '_', '-' "
                         "starting with a letter or digit", file=file, field=field_name,
                         value=name, has_value=True)


def check_annotation_times(t_grasp: float, t_deform: float, duration_s: float,
                           file: str | Path | None) -> None:
    """0 <= t_grasp <= t_deform <= duration, with named errors."""
    if not (np.isfinite(t_grasp) and 0.0 <= t_grasp <= duration_s):
        raise InputError(f"outside the trial [0, {duration_s:.6g}] s", file=file,
                         field="annotation.t_grasp_s", value=t_grasp)
    if not (np.isfinite(t_deform) and 0.0 <= t_deform <= duration_s):
        raise InputError(f"outside the trial [0, {duration_s:.6g}] s", file=file,
                         field="annotation.t_deform_s", value=t_deform)
    if t_deform < t_grasp:
        raise InputError(f"t_deform_s is before t_grasp_s={t_grasp!r}", file=file,
                         field="annotation.t_deform_s", value=t_deform)


def trials_equal(a: Trial, b: Trial, *, compare_created_at: bool = True) -> bool:
    """Exact equality of two trials' data, metadata and annotations (camera by content)."""
    if (a.object, a.trial_id, a.tactile_units, a.force_steps_N, a.sensor_model, a.notes) != (
        b.object, b.trial_id, b.tactile_units, b.force_steps_N, b.sensor_model, b.notes
    ):
        return False
    for x, y in ((a.time_s, b.time_s), (a.force_N, b.force_N), (a.step, b.step),
                 (a.tactile, b.tactile)):
        if x.shape != y.shape or not np.array_equal(x, y):
            return False
    strip = (lambda an: replace(an, created_at="")) if not compare_created_at else (lambda an: an)
    if [strip(x) for x in a.annotations] != [strip(x) for x in b.annotations]:
        return False
    if (a.camera_path is None) != (b.camera_path is None):
        return False
    return a.camera_path is None or a.camera_path.read_bytes() == b.camera_path.read_bytes()

"""CSV interchange: ``SRC/<object>/<trial_id>/{trial.json, signals.csv, camera.mp4}``.

``signals.csv`` has the 99 columns ``time_s, force_N, step, left_txl1_x, left_txl1_y,
left_txl1_z, ..., left_txl16_z, right_txl1_x, ..., right_txl16_z`` (XELA numbering: taxel 1
top-left, row by row). Numbers are written with Python's shortest round-trip repr, so an
export can be imported back bit for bit. See ``docs/dataset-format.md``.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import os
import shutil
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np

from graspstate.data.atomic import (
    atomic_write_bytes,
    atomic_write_json,
    fsync_dir,
    fsync_file,
    stage_dir,
)
from graspstate.data.jsontext import RepeatedKeyError, loads_unique_keys
from graspstate.data.store import Dataset
from graspstate.data.tabular import check_seconds, read_numeric_csv, read_text
from graspstate.data.trial import (
    AXES,
    DEFAULT_FORCE_STEPS_N,
    DEFAULT_SENSOR_MODEL,
    FINGERS,
    HUMAN,
    N_TAXELS,
    TACTILE_UNITS,
    Annotation,
    Trial,
    check_force_scale,
    check_name,
    utc_now_iso,
)
from graspstate.errors import InputError

TACTILE_COLUMNS: list[str] = [f"{finger}_txl{t}_{axis}" for finger in FINGERS
                              for t in range(1, N_TAXELS + 1) for axis in AXES]
SIGNAL_COLUMNS: list[str] = ["time_s", "force_N", "step", *TACTILE_COLUMNS]
TRIAL_KEYS = {"object", "trial_id", "tactile_units", "force_steps_N", "annotation",
              "sensor_model", "notes", "extra"}
ANNOTATION_KEYS = {"t_grasp_s", "t_deform_s", "author", "created_at", "reasoning"}
MAX_START_S = 3600.0  # a first sample later than this is a wall clock, not trial time
MAX_STEP = 2.0**31


def read_trial_folder(folder: str | Path) -> Trial:
    """Read one ``<object>/<trial_id>/`` interchange folder into a validated Trial."""
    folder = Path(folder)
    meta_path = folder / "trial.json"
    signals_path = folder / "signals.csv"
    for p in (meta_path, signals_path):
        if not p.is_file():
            raise InputError("missing file", file=p)
    meta = _read_meta(meta_path)
    _, cols = _read_signals(signals_path)
    n = cols["time_s"].shape[0]
    tactile = np.column_stack([cols[c] for c in TACTILE_COLUMNS]).reshape(n, 2, N_TAXELS, 3)
    step = cols["step"]
    bad = np.flatnonzero((step != np.round(step)) | (np.abs(step) > MAX_STEP))
    if bad.size:  # checked before the int64 cast, which would show 1e20 as -2**63
        raise InputError(f"step must be an integer 0..K-1 (row {bad[0] + 2})",
                         file=signals_path, field="step", value=float(step[bad[0]]))
    annotations = []
    if meta.get("annotation") is not None:
        a = meta["annotation"]
        annotations.append(Annotation(
            t_grasp_s=a["t_grasp_s"], t_deform_s=a["t_deform_s"], source=HUMAN,
            author=a["author"], created_at=a.get("created_at") or utc_now_iso(),
            reasoning=a.get("reasoning")))
    camera = folder / "camera.mp4"
    trial = Trial(
        object=meta["object"], trial_id=meta["trial_id"], time_s=cols["time_s"],
        force_N=cols["force_N"], step=step.astype(np.int64), tactile=tactile,
        tactile_units=meta["tactile_units"],
        force_steps_N=tuple(meta.get("force_steps_N") or DEFAULT_FORCE_STEPS_N),
        sensor_model=meta.get("sensor_model", DEFAULT_SENSOR_MODEL),
        notes=meta.get("notes", ""), annotations=annotations,
        camera_path=camera if camera.is_file() else None, extra=meta.get("extra", {}))
    try:
        trial.validate(signals_path, first_row=2)
        check_seconds(signals_path, "time_s", trial.time_s, steps=trial.step)
        check_force_scale(trial, signals_path)
        if trial.time_s[0] > MAX_START_S:
            raise InputError(f"the first row is {trial.time_s[0]:.6g} s after the trial's "
                             "start, but time_s counts seconds from the trial's start, on the "
                             "camera's clock (a Unix or boot-time clock? subtract the first "
                             "time)", file=signals_path, field="time_s",
                             value=float(trial.time_s[0]))
    except InputError as exc:
        if exc.field is not None and exc.field.startswith("annotation"):
            raise InputError(exc.reason, file=meta_path, field=exc.field, value=exc.value,
                             has_value=True) from None
        if exc.field in ("object", "trial_id", "tactile_units", "force_steps_N"):
            raise InputError(exc.reason, file=meta_path, field=exc.field, value=exc.value,
                             has_value=True) from None
        raise
    if trial.camera_path is not None:
        _check_camera(trial.camera_path, trial.time_s)
    return trial


def _check_camera(path: Path, time_s: np.ndarray) -> None:
    """``camera.mp4`` is a readable video with frames, whose frame times (PTS) share the
    samples' clock: at least they overlap the samples' time span."""
    from graspstate.data.camera import read_frame_times  # PyAV only when there is a camera

    times = read_frame_times(path)
    if times.size == 0:
        raise InputError("video has no frames", file=path)
    if times[0] > time_s[-1] or times[-1] < time_s[0]:
        raise InputError(f"frame times {times[0]:.6g}..{times[-1]:.6g} s do not overlap the "
                         f"samples' {time_s[0]:.6g}..{time_s[-1]:.6g} s: the frames' "
                         "presentation times must be on the trial's clock", file=path,
                         field="frame_times", value=float(times[0]))


def _read_meta(path: Path) -> dict[str, Any]:
    text = read_text(path)
    if not text.strip():
        raise InputError("file is empty", file=path)
    try:
        meta = loads_unique_keys(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"invalid JSON at line {exc.lineno}: {exc.msg}", file=path) from None
    except RepeatedKeyError as exc:
        raise InputError(str(exc), file=path, field=exc.key) from None
    if not isinstance(meta, dict):
        raise InputError("must hold a JSON object", file=path)
    for key in ("object", "trial_id", "tactile_units"):
        if key not in meta:
            raise InputError("missing field", file=path, field=key)
    unknown = sorted(set(meta) - TRIAL_KEYS)
    if unknown:
        raise InputError("unknown field", file=path, field=unknown[0])
    check_name(meta["object"], path, "object")
    check_name(meta["trial_id"], path, "trial_id")
    if meta["tactile_units"] not in TACTILE_UNITS:
        raise InputError(f"must be one of {list(TACTILE_UNITS)}", file=path,
                         field="tactile_units", value=meta["tactile_units"], has_value=True)
    fs = meta.get("force_steps_N")
    if fs is not None and (not isinstance(fs, list) or not fs or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in fs)):
        raise InputError("must be a non-empty list of numbers", file=path,
                         field="force_steps_N", value=fs, has_value=True)
    # the types the store reads back (a wrong one would make the dataset unreadable)
    for key, kind, what in (("sensor_model", str, "a string"), ("notes", str, "a string"),
                            ("extra", dict, "a JSON object")):
        if key in meta and not isinstance(meta[key], kind):
            raise InputError(f"must be {what}", file=path, field=key, value=meta[key],
                             has_value=True)
    ann = meta.get("annotation")
    if ann is not None:
        if not isinstance(ann, dict):
            raise InputError("must be an object", file=path, field="annotation", value=ann)
        for key in ("t_grasp_s", "t_deform_s", "author"):
            if key not in ann:
                raise InputError("missing field", file=path, field=f"annotation.{key}")
        unknown = sorted(set(ann) - ANNOTATION_KEYS)
        if unknown:
            raise InputError("unknown field", file=path, field=f"annotation.{unknown[0]}")
        for key in ("t_grasp_s", "t_deform_s"):
            v = ann[key]
            if isinstance(v, bool) or not isinstance(v, int | float) or not np.isfinite(v):
                raise InputError("must be a finite number", file=path,
                                 field=f"annotation.{key}", value=v, has_value=True)
        if not isinstance(ann["author"], str) or not ann["author"]:
            raise InputError("must be a non-empty string", file=path, field="annotation.author",
                             value=ann["author"], has_value=True)
        if ann.get("reasoning") is not None and not isinstance(ann["reasoning"], str):
            raise InputError("must be a string", file=path, field="annotation.reasoning",
                             value=ann["reasoning"], has_value=True)
        if ann.get("created_at") is not None:
            ann["created_at"] = _utc_timestamp(ann["created_at"], path)
    return meta


def _utc_timestamp(value: Any, path: Path) -> str:
    """``value`` (ISO 8601 with a UTC offset) as the store writes times: UTC, microseconds.

    Annotations are ordered by this string, so ``21:00+09:00`` must become ``12:00+00:00``.
    """
    try:
        when = datetime.fromisoformat(value) if isinstance(value, str) else None
    except ValueError:
        when = None
    if when is None or when.tzinfo is None:
        raise InputError("must be an ISO 8601 time with a UTC offset, e.g. "
                         "2026-01-31T09:30:00+09:00", file=path, field="annotation.created_at",
                         value=value, has_value=True)
    return when.astimezone(UTC).isoformat(timespec="microseconds")


def _read_signals(path: Path) -> tuple[list[str], dict[str, np.ndarray]]:
    header, cols = read_numeric_csv(path, required=SIGNAL_COLUMNS)
    tactile_cols = [c for c in header if c.endswith(("_x", "_y", "_z"))]
    if len(tactile_cols) != 2 * N_TAXELS * 3:  # pragma: no cover - guarded by exact header
        raise InputError("wrong taxel count", file=path, field="columns", value=len(tactile_cols))
    return header, cols


def find_trial_folders(src: str | Path) -> list[Path]:
    """``SRC/<object>/<trial_id>/`` folders holding a trial.json, sorted."""
    src = Path(src)
    if not src.is_dir():
        raise InputError("not a folder", file=src)
    folders = sorted(p.parent for p in src.glob("*/*/trial.json")
                     if not any(part.startswith(".") for part in p.relative_to(src).parts))
    if not folders:
        raise InputError("no <object>/<trial_id>/trial.json found", file=src)
    return folders


def import_csv(src: str | Path, dataset: str | Path) -> list[Trial]:
    """Import every trial under ``src`` into ``dataset`` (created if absent), all or nothing."""
    folders = find_trial_folders(src)
    trials = [read_trial_folder(f) for f in folders]
    for folder, trial in zip(folders, trials, strict=True):
        for key, value, name, where in (
                ("object", trial.object, folder.parent.name, "<object>"),
                ("trial_id", trial.trial_id, folder.name, "<trial_id>")):
            if value != name:
                raise InputError(f"does not match its {where} folder {name!r} (in "
                                 f"{folder.parent.name}/{folder.name}/); make them agree",
                                 file=folder / "trial.json", field=key, value=value)
    with Dataset.writing(dataset) as ds:
        ds.add_trials(trials, sources=[f / "signals.csv" for f in folders])
    return trials


def signals_csv_bytes(trial: Trial) -> bytes:
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator="\n")
    writer.writerow(SIGNAL_COLUMNS)
    flat = trial.tactile.reshape(trial.n_samples, -1)
    for i in range(trial.n_samples):
        writer.writerow([repr(float(trial.time_s[i])), repr(float(trial.force_N[i])),
                         int(trial.step[i]), *(repr(float(v)) for v in flat[i])])
    return buf.getvalue().encode("utf-8")


def export_trial(trial: Trial, out: str | Path) -> Path:
    """Write one trial as ``out/<object>/<trial_id>/`` (human annotation only).

    The files go into a hidden staging folder that is renamed into place once complete, so
    a failure leaves no half-written trial folder.
    """
    parent = Path(out) / trial.object
    folder = parent / trial.trial_id
    if folder.exists():
        raise InputError("already exists; export into an empty folder", file=folder)
    meta: dict[str, Any] = {"object": trial.object, "trial_id": trial.trial_id,
                            "tactile_units": trial.tactile_units,
                            "force_steps_N": list(trial.force_steps_N),
                            "sensor_model": trial.sensor_model}
    if trial.notes:
        meta["notes"] = trial.notes
    if trial.extra:
        meta["extra"] = trial.extra
    human = trial.human_annotation
    if human is not None:
        meta["annotation"] = {"t_grasp_s": human.t_grasp_s, "t_deform_s": human.t_deform_s,
                              "author": human.author, "created_at": human.created_at}
        if human.reasoning is not None:
            meta["annotation"]["reasoning"] = human.reasoning
    parent.mkdir(parents=True, exist_ok=True)
    stage = stage_dir(parent, trial.trial_id)
    try:
        atomic_write_bytes(stage / "signals.csv", signals_csv_bytes(trial))
        if trial.camera_path is not None:
            shutil.copyfile(trial.camera_path, stage / "camera.mp4")
            fsync_file(stage / "camera.mp4")
        atomic_write_json(stage / "trial.json", meta)
        os.rename(stage, folder)
        fsync_dir(parent)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return folder


def _check_export_folder(out: Path) -> None:
    """``out`` is a folder to write into: not an existing file, and not under one (the same
    check as the CLI's ``check_output_folder``, for callers of :func:`export_csv`)."""
    if out.exists() and not out.is_dir():
        raise InputError("exists and is not a folder; give a folder to export into",
                         file=out, field="out")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise InputError("is not a folder, so the export folder cannot be made under "
                                 "it", file=parent, field="out", value=str(out))
            return


def export_csv(dataset: str | Path, out: str | Path, objects: list[str] | None = None) -> int:
    """Export every trial (of ``objects``) of ``dataset`` to ``out``; returns the count.

    All or nothing: an ``out`` that is a file (or lies under one) and an existing
    ``out/<object>/<trial_id>`` are refused before anything is written, and on any error the
    trial folders (and empty folders) this call made are removed.
    """
    out = Path(out)
    _check_export_folder(out)
    ds = Dataset(dataset)
    known = ds.objects()
    for obj in objects or known:
        if obj not in known:
            raise InputError("no such object in the dataset", file=ds.root, field="object",
                             value=obj)
    pairs = [(obj, tid) for obj in objects or known for tid in ds.trial_ids(obj)]
    for obj, tid in pairs:
        if (out / obj / tid).exists():
            raise InputError("already exists; export into an empty folder",
                             file=out / obj / tid)
    made = [p for p in (out, *(out / obj for obj in dict.fromkeys(o for o, _ in pairs)))
            if not p.exists()]
    written: list[Path] = []
    try:
        for obj, tid in pairs:
            written.append(export_trial(ds.load(obj, tid), out))
    except BaseException:
        for folder in written:
            shutil.rmtree(folder, ignore_errors=True)
        for folder in reversed(made):
            with contextlib.suppress(OSError):
                folder.rmdir()  # only if empty: whatever else is there stays
        raise
    return len(pairs)

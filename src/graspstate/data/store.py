"""The on-disk dataset store (format documented in ``docs/dataset-format.md``).

::

    DS/
      dataset.json                      {"format": "graspstate-dataset", "format_version": 1}
      <object>/<trial_id>/
        trial.json                      metadata (format_version, units, force steps, extra)
        samples.npz                     time_s, force_N, step, tactile (no pickle)
        annotations.json                append-only list of annotations
        camera.mp4                      optional hand-camera video, frame times = PTS
      _cache/                           tool caches (e.g. supervisor responses); not trials

Every write is atomic: files go through a temp file and a rename; new trials are built in a
hidden staging folder and renamed into place, and a batch of trials lands all or nothing.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import re
import shutil
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graspstate.data.atomic import (
    atomic_write_bytes,
    atomic_write_json,
    file_lock,
    fsync_dir,
    fsync_file,
    stage_dir,
)
from graspstate.data.jsontext import RepeatedKeyError, loads_unique_keys
from graspstate.data.npz import read_npz
from graspstate.data.tabular import read_text
from graspstate.data.trial import (
    NAME_PATTERN,
    Annotation,
    Trial,
    check_annotation_fields,
    check_annotation_times,
    check_extra_json,
    created_at_time,
)
from graspstate.errors import FormatVersionError, InputError

DATASET_FORMAT = "graspstate-dataset"
TRIAL_FORMAT = "graspstate-trial"
ANNOTATIONS_FORMAT = "graspstate-annotations"
FORMAT_VERSION = 1
SAMPLE_ARRAYS = ("time_s", "force_N", "step", "tactile")
TRIAL_REQUIRED_KEYS = ("object", "trial_id", "tactile_units", "force_steps_N")


def _natural_key(name: str) -> list[Any]:
    return [int(p) if p.isdigit() else p for p in re.split(r"(\d+)", name)]


class Dataset:
    """A folder of objects, each a folder of trials."""

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        meta = self.root / "dataset.json"
        if not meta.is_file():
            raise InputError("not a graspstate dataset (no dataset.json)", file=self.root)
        info = _read_json(meta)
        if info.get("format") != DATASET_FORMAT:
            raise InputError("not a graspstate dataset", file=meta, field="format",
                             value=info.get("format"), has_value=True)
        _check_version(meta, info)

    # ------------------------------------------------------------ creation
    @classmethod
    def create(cls, root: str | Path, *, exist_ok: bool = True) -> Dataset:
        """Open ``root`` as a dataset, creating an empty one if the folder has none."""
        root = Path(root)
        if root.exists() and not root.is_dir():
            raise InputError("exists and is not a folder; a dataset is a folder", file=root)
        meta = root / "dataset.json"
        if meta.exists():
            if not exist_ok:
                raise InputError("dataset already exists", file=root)
            return cls(root)
        if root.exists() and any(p for p in root.iterdir() if not p.name.startswith(".")):
            if meta.is_file():  # another process created this dataset a moment ago
                return cls(root)
            raise InputError("folder exists, is not empty and is not a dataset", file=root)
        root.mkdir(parents=True, exist_ok=True)
        _write_dataset_meta(root)
        return cls(root)

    @classmethod
    @contextlib.contextmanager
    def writing(cls, root: str | Path) -> Iterator[Dataset]:
        """``Dataset.create(root)`` for a command that adds trials; if the block fails, undo
        only what this call wrote, and only while the dataset holds no trial.

        Under the dataset's lock (the one :meth:`add_trials` takes), a dataset that this call
        created and that holds no trial (none of ours, none another process added meanwhile)
        loses the ``dataset.json`` and ``.lock`` this call made; the folder itself is removed
        only if this call made it and it is empty (``rmdir``, never a recursive delete). A
        dataset that existed before, or any trial, is never touched.
        """
        root = Path(root)
        made_root = not root.exists()
        made_meta = not (root / "dataset.json").exists()
        made_lock = not (root / ".lock").exists()
        ds = cls.create(root)
        try:
            yield ds
        except BaseException:
            if made_meta:
                _undo_create(root, remove_lock=made_lock, remove_root=made_root)
            raise

    # ------------------------------------------------------------- reading
    def objects(self) -> list[str]:
        return sorted((p.name for p in self.root.iterdir()
                       if p.is_dir() and NAME_PATTERN.fullmatch(p.name)
                       and any(self._trial_dirs(p.name))), key=_natural_key)

    def _trial_dirs(self, obj: str) -> Iterator[Path]:
        folder = self.root / obj
        if not folder.is_dir():
            return iter(())
        return (p for p in folder.iterdir()
                if p.is_dir() and NAME_PATTERN.fullmatch(p.name) and (p / "trial.json").is_file())

    def trial_ids(self, obj: str) -> list[str]:
        return sorted((p.name for p in self._trial_dirs(obj)), key=_natural_key)

    def has_trial(self, obj: str, trial_id: str) -> bool:
        return (self.trial_dir(obj, trial_id) / "trial.json").is_file()

    def trial_dir(self, obj: str, trial_id: str) -> Path:
        return self.root / obj / trial_id

    def cache_dir(self, name: str) -> Path:
        path = self.root / "_cache" / name
        path.mkdir(parents=True, exist_ok=True)
        return path

    def load(self, obj: str, trial_id: str) -> Trial:
        folder = self.trial_dir(obj, trial_id)
        meta_path = folder / "trial.json"
        if not meta_path.is_file():
            raise InputError("no such trial", file=folder)
        meta = _read_json(meta_path)
        if meta.get("format") != TRIAL_FORMAT:
            raise InputError("not a graspstate trial", file=meta_path, field="format",
                             value=meta.get("format"), has_value=True)
        _check_version(meta_path, meta)
        _check_trial_meta(meta_path, meta, obj, trial_id)
        arrays = _read_samples(folder / "samples.npz")
        camera = folder / "camera.mp4"
        trial = Trial(
            object=obj, trial_id=trial_id,
            tactile_units=meta["tactile_units"],
            force_steps_N=tuple(meta["force_steps_N"]),
            sensor_model=meta.get("sensor_model", ""), notes=meta.get("notes", ""),
            annotations=self.annotations(obj, trial_id),
            camera_path=camera if camera.is_file() else None,
            extra=meta.get("extra", {}), **arrays,
        )
        return trial.validate(folder)

    def trials(self, obj: str | None = None) -> Iterator[Trial]:
        for o in [obj] if obj is not None else self.objects():
            for tid in self.trial_ids(o):
                yield self.load(o, tid)

    def annotations(self, obj: str, trial_id: str) -> list[Annotation]:
        path = self.trial_dir(obj, trial_id) / "annotations.json"
        if not path.is_file():
            return []
        doc = _read_json(path)
        _check_version(path, doc)
        items = doc.get("annotations", [])
        if not isinstance(items, list):
            raise InputError("must be a JSON list", file=path, field="annotations",
                             value=items, has_value=True)
        return [Annotation.from_json(a, file=path) for a in items]

    # ------------------------------------------------------------- writing
    def add_trials(self, trials: Sequence[Trial], *, sources: Sequence[str | Path] | None = None,
                   move_camera: bool = False) -> list[Path]:
        """Add new trials, all or nothing.

        Every trial is validated first; a trial id that already exists (in the store or twice
        in ``trials``) is an error. ``sources`` names the file each trial came from, for error
        messages. Cameras are copied (or moved with ``move_camera``) from ``trial.camera_path``.
        """
        sources = list(sources) if sources is not None else [None] * len(trials)
        seen: set[tuple[str, str]] = set()
        for trial, src in zip(trials, sources, strict=True):
            trial.validate(src)
            check_extra_json(trial, src)
            key = (trial.object, trial.trial_id)
            if key in seen:
                raise InputError("trial id appears twice in this import",
                                 file=src or self.trial_dir(trial.object, trial.trial_id),
                                 field="trial_id", value=trial.trial_id)
            seen.add(key)
            if trial.camera_path is not None and not trial.camera_path.is_file():
                raise InputError("camera file not found", file=trial.camera_path)
        with file_lock(self.root / ".lock"):
            for trial, src in zip(trials, sources, strict=True):
                if self.has_trial(trial.object, trial.trial_id):
                    raise InputError("trial id already exists in the dataset",
                                     file=src or self.trial_dir(trial.object, trial.trial_id),
                                     field="trial_id", value=trial.trial_id)
                final = self.trial_dir(trial.object, trial.trial_id)
                if final.exists() and not (final.is_dir() and not any(final.iterdir())):
                    raise InputError("is in the way of this trial and is not a trial (no "
                                     "trial.json); move it out of the dataset", file=final,
                                     field="trial_id", value=trial.trial_id)
            if not (self.root / "dataset.json").is_file():
                # A failed Dataset.writing of another process that created this dataset
                # undid it (no trial was in it yet) after we opened it: make it again.
                _write_dataset_meta(self.root)
            staged: list[tuple[Path, Path]] = []
            placed: list[Path] = []
            try:
                for trial in trials:
                    parent = self.root / trial.object
                    parent.mkdir(parents=True, exist_ok=True)
                    stage = stage_dir(parent, trial.trial_id)
                    staged.append((stage, parent / trial.trial_id))
                    _write_trial_files(stage, trial, move_camera=move_camera)
                for stage, final in staged:
                    if final.exists():  # empty leftover folder from an old crash
                        final.rmdir()
                    os.rename(stage, final)
                    placed.append(final)
                for parent in {final.parent for _, final in staged}:
                    fsync_dir(parent)
            except BaseException:
                for final in placed:
                    shutil.rmtree(final, ignore_errors=True)
                for stage, _ in staged:
                    shutil.rmtree(stage, ignore_errors=True)
                for trial in trials:
                    with contextlib.suppress(OSError):
                        (self.root / trial.object).rmdir()  # only if we left it empty
                raise
        return [final for _, final in staged]

    def add_annotation(self, obj: str, trial_id: str, annotation: Annotation) -> None:
        """Append an annotation. Never edits or removes an existing one, human or not."""
        folder = self.trial_dir(obj, trial_id)
        if not (folder / "trial.json").is_file():
            raise InputError("no such trial", file=folder)
        check_annotation_fields(annotation, folder / "annotations.json")
        if created_at_time(annotation.created_at) is None:  # annotations are ordered by it
            raise InputError("must be an ISO 8601 time with a UTC offset, e.g. "
                             "2026-01-31T09:30:00+09:00", file=folder / "annotations.json",
                             field="annotation.created_at", value=annotation.created_at,
                             has_value=True)
        with file_lock(folder / ".annotations.lock"):
            trial = self.load(obj, trial_id)
            check_annotation_times(annotation.t_grasp_s, annotation.t_deform_s,
                                   trial.duration_s, folder / "annotations.json")
            _write_annotations(folder, [*trial.annotations, annotation])


def _write_dataset_meta(root: Path) -> None:
    atomic_write_json(root / "dataset.json",
                      {"format": DATASET_FORMAT, "format_version": FORMAT_VERSION})


def _holds_trials(root: Path) -> bool:
    """Any ``<object>/<trial>/trial.json`` under ``root``, whatever the names (conservative)."""
    return any(root.glob("*/*/trial.json"))


def _undo_create(root: Path, *, remove_lock: bool, remove_root: bool) -> None:
    """Remove the ``dataset.json`` (and ``.lock``, folder) of a failed :meth:`Dataset.writing`.

    Best effort: an error here never hides the command's own error.
    """
    lock = root / ".lock"
    try:
        if not root.is_dir():
            return
        with file_lock(lock):
            if _holds_trials(root):
                return
            (root / "dataset.json").unlink(missing_ok=True)
            if remove_lock:
                lock.unlink(missing_ok=True)
        if remove_root:
            root.rmdir()  # only if empty: whatever else is there stays
    except OSError:
        pass


def _write_trial_files(folder: Path, trial: Trial, *, move_camera: bool) -> None:
    meta = {
        "format": TRIAL_FORMAT,
        "format_version": FORMAT_VERSION,
        "object": trial.object,
        "trial_id": trial.trial_id,
        "tactile_units": trial.tactile_units,
        "force_steps_N": list(trial.force_steps_N),
        "sensor_model": trial.sensor_model,
        "notes": trial.notes,
        "n_samples": trial.n_samples,
        "n_steps": trial.n_steps,
        "extra": trial.extra,
    }
    buf = io.BytesIO()
    np.savez(buf, time_s=trial.time_s, force_N=trial.force_N, step=trial.step,
             tactile=trial.tactile)
    atomic_write_bytes(folder / "samples.npz", buf.getvalue())
    _write_annotations(folder, trial.annotations)
    if trial.camera_path is not None:
        target = folder / "camera.mp4"
        if move_camera:
            shutil.move(trial.camera_path, target)
        else:
            shutil.copyfile(trial.camera_path, target)
        fsync_file(target)
    atomic_write_json(folder / "trial.json", meta)  # last: marks the folder as a trial


def _write_annotations(folder: Path, annotations: Iterable[Annotation]) -> None:
    atomic_write_json(folder / "annotations.json", {
        "format": ANNOTATIONS_FORMAT, "format_version": FORMAT_VERSION,
        "annotations": [a.to_json() for a in annotations]})


def _check_trial_meta(path: Path, meta: dict[str, Any], obj: str, trial_id: str) -> None:
    """Required keys are present and ``object``/``trial_id`` match the trial's folders."""
    for key in TRIAL_REQUIRED_KEYS:
        if key not in meta:
            raise InputError("missing field", file=path, field=key)
    for key, folder_name in (("object", obj), ("trial_id", trial_id)):
        if meta[key] != folder_name:
            raise InputError(f"does not match the folder name {folder_name!r} (a copied or "
                             "renamed trial folder?); make them agree", file=path, field=key,
                             value=meta[key], has_value=True)
    fs = meta["force_steps_N"]
    if not isinstance(fs, list) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) for v in fs):
        raise InputError("must be a list of numbers", file=path, field="force_steps_N",
                         value=fs, has_value=True)
    for key, kind in (("sensor_model", str), ("notes", str), ("extra", dict)):
        if key in meta and not isinstance(meta[key], kind):
            raise InputError(f"must be a JSON {'object' if kind is dict else 'string'}",
                             file=path, field=key, value=meta[key], has_value=True)


def _read_samples(path: Path) -> dict[str, np.ndarray]:
    """The sample arrays of ``samples.npz``; a missing or corrupt file is an InputError."""
    arrays = read_npz(path, SAMPLE_ARRAYS)
    _check_sample_dtypes(path, arrays)
    return arrays


def _check_sample_dtypes(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Real numbers in every array and whole numbers in ``step`` (a fractional step would be
    truncated without a word when the Trial converts it to int64)."""
    for name, arr in arrays.items():
        if arr.dtype.kind not in "iuf":
            raise InputError("must hold real numbers (an int or float dtype)", file=path,
                             field=name, value=str(arr.dtype))
    step = arrays["step"]
    if step.dtype.kind == "f":
        bad = np.flatnonzero(~np.isfinite(step) | (step != np.round(step)))
        if bad.size:
            raise InputError(f"must be whole numbers (sample {bad[0]})", file=path,
                             field="step", value=float(step[bad[0]]))


def _read_json(path: Path) -> dict[str, Any]:
    text = read_text(path)
    if not text.strip():
        raise InputError("file is empty", file=path)
    try:
        doc = loads_unique_keys(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"invalid JSON at line {exc.lineno} column {exc.colno}: {exc.msg}",
                         file=path) from exc
    except RepeatedKeyError as exc:
        raise InputError(str(exc), file=path, field=exc.key) from None
    if not isinstance(doc, dict):
        raise InputError("must hold a JSON object", file=path)
    return doc


def _check_version(path: Path, doc: dict[str, Any]) -> None:
    version = doc.get("format_version")
    if version != FORMAT_VERSION:
        raise FormatVersionError(
            f"{path}: format_version={version!r}: this graspstate reads format_version "
            f"{FORMAT_VERSION}; convert the file or use a matching graspstate version")

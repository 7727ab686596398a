"""A contact sheet: hand-camera frames before grasp, at grasp, at deformation and at 1.4 N.

Frames are read back from each trial's MP4 (what an annotator or the supervisor sees), and
chosen by the trial's physical ground truth. Only the four key frames are decoded to RGB and
kept, so a long trial's video fits. Each title gives the frame's time and the commanded force
in effect then (the step of the latest sample at or before it, 3 significant digits, as in
the composite's header).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from graspstate.data.atomic import atomic_write_png
from graspstate.data.camera import read_frame_times
from graspstate.data.trial import Trial
from graspstate.errors import InputError

COLUMNS = ("before grasp", "at grasp", "at deformation", "end of ramp")


def key_frame_times(trial: Trial) -> list[float]:
    """Times (s) of the four sheet columns from ``extra["ground_truth"]`` (or the human
    annotation): 0.5 s (fingers still closing), first frame at t_grasp, first at t_deform,
    the last frame."""
    gt = trial.ground_truth or {}
    ann = trial.human_annotation
    t_grasp = gt.get("t_grasp_s", ann.t_grasp_s if ann else None)
    t_deform = gt.get("t_deform_s", ann.t_deform_s if ann else None)
    if t_grasp is None or t_deform is None:
        raise InputError("trial has no grasp/deformation times to pick frames by",
                         file=f"{trial.object}/{trial.trial_id}", field="ground_truth")
    before = max(0.0, min(0.5, float(t_grasp) - 0.5))
    return [before, float(t_grasp), float(t_deform), trial.duration_s]


def key_frames(trial: Trial) -> list[tuple[float, np.ndarray]]:
    """(time, frame) for each column: the first frame at or after each key time."""
    if trial.camera_path is None:
        raise InputError("trial has no camera video", file=f"{trial.object}/{trial.trial_id}",
                         field="camera_path")
    from graspstate.video import read_frames_at

    # no decode check: read_frames_at decodes up to the last key frame (errors named)
    times = read_frame_times(trial.camera_path, decode_check=False)
    if times.size == 0:
        raise InputError("camera video has no frames", file=trial.camera_path)
    picks = []
    for t in key_frame_times(trial):
        after = np.flatnonzero(times >= t - 1e-6)
        picks.append(int(after[0]) if after.size else len(times) - 1)
    return read_frames_at(trial.camera_path, picks)


def write_contact_sheet(trials: Sequence[Trial], path: str | Path, *, dpi: int = 110) -> Path:
    """One row per trial, the four key frames as columns, to a PNG (atomic write)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.figure import Figure

    if not trials:
        raise InputError("no trials for the contact sheet", field="trials", value=0)
    rows = [key_frames(t) for t in trials]
    h, w = rows[0][0][1].shape[:2]
    fig = Figure(figsize=(4 * w / 100 * 1.02, len(rows) * (h / 100 + 0.35)))
    axes = fig.subplots(len(rows), 4, squeeze=False)
    for r, (trial, frames) in enumerate(zip(trials, rows, strict=True)):
        gt = trial.ground_truth or {}
        for c, (t, frame) in enumerate(frames):
            ax = axes[r][c]
            ax.imshow(frame)
            ax.set_xticks([])
            ax.set_yticks([])
            j = int(np.clip(np.searchsorted(trial.time_s, t + 1e-9, side="right") - 1, 0,
                            trial.n_samples - 1))
            force = trial.force_steps_N[int(trial.step[j])]
            ax.set_title(f"{COLUMNS[c]}: t={t:.2f} s, {force:.3g} N", fontsize=7)
            if c == 0:
                ax.set_ylabel(f"{trial.object}\n{trial.trial_id}", fontsize=8)
        if gt:
            axes[r][3].text(1.02, 0.5, f"grasp step {gt.get('grasp_step')}\n"
                            f"deform step {gt.get('deform_step')}", transform=axes[r][3].transAxes,
                            fontsize=7, va="center")
    fig.suptitle("graspstate simulator: hand camera at the ground-truth times", fontsize=9)
    fig.tight_layout()
    out = atomic_write_png(path, fig, dpi=dpi)
    plt.close("all")
    return out

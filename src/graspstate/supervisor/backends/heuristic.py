"""An offline, deterministic supervisor read from the composite video's pixels (no model).

It is what it says: a two-threshold rule on two signals measured in every composite frame,
not a vision-language model. It needs no network, so it makes the whole pipeline run
offline, and it only reads pixels and frame times, so it runs the same on a real robot's
composite videos (it never sees a trial's samples, annotations or simulator ground truth).

Signals per frame ``i`` (frame times from the MP4's timestamps), from the heatmap half:
``z[i, f, j]`` is the intensity of taxel ``j`` of finger ``f`` decoded from its cell colour
(fraction of the object's colour scale, :func:`graspstate.video.decode_heatmap`), and

- ``contact[i] = min_f mean_j [z[i, f, j] > CONTACT_LEVEL]``: the share of the pad in
  contact on the less-covered finger. The paper's ``t_grasp`` is when no gap is left between
  gripper and object: both pads lie on the object, not just touch it at one point;
- ``pressure[i] = max_f mean_j z[i, f, j]``: the mean pressure of the harder-pressed pad, a
  proxy of how far the fingers have pushed into the object (``t_deform``: dents appear);

and from the camera half, ``change[i, g]``: the mean absolute grey-level difference (0..1)
between frames ``i`` and ``g`` after 4x4 box averaging: how much the scene (the object's
outline under the fingers) has changed since the grasp frame ``g``.

The tactile signals are smoothed by a running median of 3 frames (compression noise). Rule:
``t_grasp`` = first frame with ``contact >= theta_grasp``; ``t_deform`` = first frame at or
after the grasp frame with ``deform_signal >= theta_deform``, where the deformation signal is
the pressure or the camera change since the grasp.

Calibration on the k human-annotated references: a reference's level for an event at time
``tau`` is the mid-point of the signal between the last frame before ``tau`` and the first at
or after it. The threshold is the candidate among the references' levels (and their median)
that minimises the summed absolute time error over the references, ties going to the one
nearest the median; with one reference it is that reference's level. The deformation signal
is the pressure unless, with k >= 2, the camera change has the smaller leave-one-out time
error over the references (each reference predicted with the threshold fitted on the
others). With k = 0 the documented defaults apply: ``DEFAULT_GRASP_CONTACT`` (three quarters
of both pads in contact) and ``DEFAULT_DEFORM_PRESSURE`` (half of the object's colour scale).

Why these signals: on simulated trials the share of the pad in contact marks the grasp far
better than the mean heatmap intensity or the camera change against the first frame (one
finger often touches first and pushes the object before the other lies flat); see
``docs/supervisor.md`` for the measurements.
"""

from __future__ import annotations

import json
import threading
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from graspstate.data.camera import iter_frames
from graspstate.supervisor.backends.base import Backend, BackendReply
from graspstate.supervisor.prompt import LabelRequest, VideoRef
from graspstate.video import Composite, camera_region, decode_heatmap, format_mmss

MODEL = "frames-v2"
CONTACT_LEVEL = 0.01
BOX = 4
DEFORM_SIGNALS = ("pressure", "camera")
DEFAULT_GRASP_CONTACT = 0.75
DEFAULT_DEFORM_PRESSURE = 0.5


@dataclass(frozen=True)
class FrameSignals:
    times: np.ndarray          # (F,) s
    contact: np.ndarray        # (F,) in [0, 1]
    pressure: np.ndarray       # (F,) in [0, 1]
    gray: np.ndarray | None = None  # (F, h, w) box-averaged camera grey levels in [0, 1]

    def change_since(self, g: int) -> np.ndarray:
        """Camera change (F,) against frame ``g``; zeros without a camera."""
        if self.gray is None:
            return np.zeros_like(self.times)
        return np.abs(self.gray - self.gray[g]).mean(axis=(1, 2))

    def deform_series(self, kind: str, g: int) -> np.ndarray:
        return self.pressure if kind == "pressure" else self.change_since(g)

    def frame_at(self, t_s: float) -> int:
        """Index of the first frame at or after ``t_s`` (the last frame if none)."""
        return int(min(np.searchsorted(self.times, t_s - 1e-6, side="left"),
                       self.times.size - 1))


def signals_from_taxels(times: np.ndarray, z: np.ndarray,
                        gray: np.ndarray | None = None) -> FrameSignals:
    """Signals from decoded taxel intensities ``z`` (F, 2, 16) and camera grey levels."""
    contact = (z > CONTACT_LEVEL).mean(axis=2).min(axis=1)
    pressure = z.mean(axis=2).max(axis=1)
    return FrameSignals(np.asarray(times, dtype=np.float64), _smooth(contact),
                        _smooth(pressure), gray)


def _box(gray: np.ndarray, b: int) -> np.ndarray:
    h, w = (gray.shape[0] // b) * b, (gray.shape[1] // b) * b
    return gray[:h, :w].reshape(h // b, b, w // b, b).mean(axis=(1, 3))


def frame_signals(video: str | Path, composite: Composite) -> FrameSignals:
    """Decode a composite MP4 into the heuristic's per-frame signals."""
    times, z, gray = [], [], []
    for t, frame in iter_frames(video):
        times.append(t)
        z.append(decode_heatmap(frame, composite.layout))
        cam = camera_region(frame, composite.layout)
        if cam is not None:
            gray.append(_box(cam.astype(np.float64) @ np.array([0.299, 0.587, 0.114]) / 255.0,
                             BOX).astype(np.float32))
    return signals_from_taxels(np.asarray(times), np.stack(z),
                               np.stack(gray) if gray else None)


def _smooth(x: np.ndarray) -> np.ndarray:
    """Running median of 3 frames (one-frame spikes from compression do not cross)."""
    if x.size < 3:
        return x
    padded = np.r_[x[0], x, x[-1]]
    return np.median(np.stack([padded[:-2], padded[1:-1], padded[2:]]), axis=0)


def crossing_level(signal: np.ndarray, idx: int) -> float:
    """Mid-point between the signal just before frame ``idx`` and at it."""
    before = signal[idx - 1] if idx > 0 else signal[idx]
    return float((before + signal[idx]) / 2.0)


def first_crossing(signal: np.ndarray, threshold: float, start: int = 0) -> int | None:
    hits = np.flatnonzero(signal[start:] >= threshold)
    return int(start + hits[0]) if hits.size else None


@dataclass(frozen=True)
class Calibration:
    grasp_contact: float
    deform_signal: str    # "pressure" or "camera"
    deform_level: float
    source: str           # "defaults" or "k references"


def _time_error(series: np.ndarray, times: np.ndarray, theta: float, start: int,
                tau: float) -> float:
    hit = first_crossing(series, theta, start)
    return abs(float(times[hit] if hit is not None else times[-1]) - tau)


def fit_threshold(refs: list[tuple[np.ndarray, np.ndarray, float, int]]) -> float:
    """Threshold for one event from references (series, frame times, human time, start)."""
    levels = [crossing_level(x, _frame_at(t, tau)) for x, t, tau, _ in refs]
    median = float(np.median(levels))
    best: tuple[float, float, float] | None = None
    for theta in sorted({*levels, median}):
        err = sum(_time_error(x, t, theta, start, tau) for x, t, tau, start in refs)
        key = (round(err, 9), abs(theta - median), theta)
        if best is None or key < best:
            best = key
    assert best is not None
    return best[2]


def _frame_at(times: np.ndarray, t_s: float) -> int:
    return int(min(np.searchsorted(times, t_s - 1e-6, side="left"), times.size - 1))


def calibrate(refs: list[tuple[FrameSignals, float, float]]) -> Calibration:
    """Thresholds from references (signals, human t_grasp, human t_deform); see module doc."""
    if not refs:
        return Calibration(DEFAULT_GRASP_CONTACT, "pressure", DEFAULT_DEFORM_PRESSURE,
                           "defaults")
    grasp = fit_threshold([(s.contact, s.times, tg, 0) for s, tg, _ in refs])
    starts = [s.frame_at(tg) for s, tg, _ in refs]

    def items(kind: str) -> list[tuple[np.ndarray, np.ndarray, float, int]]:
        return [(s.deform_series(kind, g), s.times, td, g)
                for (s, _, td), g in zip(refs, starts, strict=True)]

    kinds = [k for k in DEFORM_SIGNALS
             if k == "pressure" or all(s.gray is not None for s, _, _ in refs)]
    choice = "pressure"
    if len(refs) >= 2 and len(kinds) > 1:
        loo = {}
        for kind in kinds:
            its = items(kind)
            loo[kind] = sum(_time_error(x, t, fit_threshold(its[:i] + its[i + 1:]), g, td)
                            for i, (x, t, td, g) in enumerate(its))
        choice = min(kinds, key=lambda k: (round(loo[k], 9), kinds.index(k)))
    return Calibration(grasp, choice, fit_threshold(items(choice)), f"{len(refs)} references")


def predict(sig: FrameSignals, cal: Calibration, duration_s: float) -> tuple[float, float, str]:
    """(t_grasp_s, t_deform_s, reasoning) for one target."""
    g = first_crossing(sig.contact, cal.grasp_contact)
    if g is None:
        t = min(float(sig.times[-1]), duration_s)
        return t, t, (f"pad contact never reached {cal.grasp_contact:.3f} on both fingers: no "
                      "grasp seen; both times set to the end")
    series = sig.deform_series(cal.deform_signal, g)
    d = first_crossing(series, cal.deform_level, g)
    t_g = min(float(sig.times[g]), duration_s)
    t_d = min(float(sig.times[d]), duration_s) if d is not None else duration_s
    what = "pad pressure" if cal.deform_signal == "pressure" else "camera change since grasp"
    reason = (f"heuristic ({cal.source}): pad contact {sig.contact[g]:.3f} >= "
              f"{cal.grasp_contact:.3f} on both fingers first at frame {g}; {what} "
              + (f"{series[d]:.3f} >= {cal.deform_level:.3f} first at frame {d}"
                 if d is not None else f"never reached {cal.deform_level:.3f}"))
    return t_g, max(t_d, t_g), reason


class HeuristicBackend(Backend):
    """Offline supervisor; ``generate`` answers in the same JSON as a VLM would."""

    name = "heuristic"

    def __init__(self, model: str = MODEL) -> None:
        if model != MODEL:
            raise ValueError(f"the heuristic backend has one model, {MODEL!r}")
        self.model = model
        self._signals: dict[str, FrameSignals] = {}
        self._lock = threading.Lock()

    def signals(self, video: VideoRef) -> FrameSignals:
        with self._lock:
            hit = self._signals.get(video.sha256)
        if hit is not None:
            return hit
        if video.meta_path is None:
            raise ValueError(f"{video.path}: the heuristic needs the composite's layout sidecar")
        sig = frame_signals(video.path, Composite.load(video.meta_path))
        with self._lock:
            self._signals[video.sha256] = sig
        return sig

    def generate(self, request: LabelRequest) -> BackendReply:
        refs = [(self.signals(r.video), r.t_grasp_s, r.t_deform_s)
                for r in request.references]
        cal = calibrate(refs)
        t_g, t_d, reason = predict(self.signals(request.target), cal, request.duration_s)
        text = json.dumps({"reasoning": reason, "t_grasp": format_mmss(t_g, 3),
                           "t_deform": format_mmss(t_d, 3)})
        return BackendReply(text, self.model, 0, 0, "STOP")


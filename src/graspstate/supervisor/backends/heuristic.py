"""An offline, deterministic supervisor read from the composite video's pixels (no model).

It is what it says: threshold rules on three signals measured in every composite frame,
calibrated on the references, not a vision-language model. It needs no network, so it makes
the whole pipeline run offline, and it only reads pixels and frame times, so it runs the
same on a real robot's composite videos (it never sees a trial's samples, annotations or
simulator ground truth).

Signals per frame ``i`` (frame times from the MP4's timestamps). From the heatmap half, with
``z[i, f, j]`` the intensity of taxel ``j`` of finger ``f`` decoded from its cell colour
(fraction of the object's colour scale, :func:`graspstate.video.decode_heatmap`):

- ``contact[i] = min_f mean_j [z[i, f, j] > CONTACT_LEVEL]``: the share of the pad in
  contact on the less-covered finger. The paper's ``t_grasp`` is when no gap is left between
  gripper and object: both pads lie on the object, not just touch it at one point;
- ``pressure[i] = max_f mean_j z[i, f, j]``: the mean pressure of the harder-pressed pad, a
  proxy of how far the fingers have pushed into the object;

and from the camera half, ``change[i, g]``: the 95th percentile over the camera panel's
pixels (after 4x4 box averaging) of the absolute grey-level difference (0..1) between frames
``i`` and ``g``: how much the most-changed part of the image (the object's outline under the
fingers: dents, bulges, creases) has changed since the grasp frame ``g``. The tactile
signals are smoothed by a running median of 3 frames (compression noise).

Calibration, one threshold per reference and signal: for an event at the human time
``tau`` searched from frame ``s``, ``lo`` is the signal's maximum over the frames from ``s``
to just before ``tau`` and ``hi`` its maximum over the frames from ``tau`` to
``tau + TOLERANCE_S``; the threshold ``(lo + hi) / 2`` (``hi`` when no frame precedes ``tau``)
puts the first crossing at ``tau`` or at most ``TOLERANCE_S`` later on that reference.

Prediction: ``t_grasp`` is the mean, over the references, of the first time ``contact``
reaches each reference's threshold; from the grasp frame ``g`` on, ``t_deform`` is the mean
over the references of the first time the camera change since ``g`` reaches that
reference's threshold (the pressure stands in when a composite has no camera). A signal that
never reaches a threshold gives the last frame's time. With k = 0 the documented defaults
apply: ``DEFAULT_GRASP_CONTACT`` (three quarters of both pads in contact) and
``DEFAULT_DEFORM_PRESSURE`` (half of the object's colour scale) on the pressure.

How the signals and the averaging were chosen is measured in ``docs/supervisor.md``.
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

MODEL = "frames-v4"
CONTACT_LEVEL = 0.01
TOLERANCE_S = 0.4
DEFAULT_GRASP_CONTACT = 0.75
DEFAULT_DEFORM_PRESSURE = 0.5
BOX = 4
CHANGE_PERCENTILE = 95.0
SIGNAL_CACHE_VIDEOS = 64  # decoded signals kept in memory (a few MB per video)


@dataclass(frozen=True)
class FrameSignals:
    times: np.ndarray          # (F,) s
    contact: np.ndarray        # (F,) in [0, 1]
    pressure: np.ndarray       # (F,) in [0, 1]
    gray: np.ndarray | None = None  # (F, h, w) box-averaged camera grey levels in [0, 1]

    def frame_at(self, t_s: float) -> int:
        """Index of the first frame at or after ``t_s`` (the last frame if none)."""
        return int(min(np.searchsorted(self.times, t_s - 1e-6, side="left"),
                       self.times.size - 1))

    def change_since(self, g: int) -> np.ndarray:
        """Camera change (F,) against frame ``g``; zeros without a camera."""
        if self.gray is None:
            return np.zeros_like(self.times)
        diff = np.abs(self.gray.astype(np.float64) - self.gray[g]).reshape(self.times.size, -1)
        return np.percentile(diff, CHANGE_PERCENTILE, axis=1)

    def cue(self, kind: str, g: int) -> np.ndarray:
        return self.pressure if kind == "pressure" else self.change_since(g)

    def cues(self) -> tuple[str, ...]:
        """Deformation cues this video has: pressure always, camera change with a camera."""
        return ("pressure", "camera") if self.gray is not None else ("pressure",)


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


def first_crossing(signal: np.ndarray, threshold: float, start: int = 0) -> int | None:
    hits = np.flatnonzero(signal[start:] >= threshold)
    return int(start + hits[0]) if hits.size else None


def reference_threshold(signal: np.ndarray, times: np.ndarray, tau: float,
                        start: int = 0) -> float:
    """One reference's threshold for an event at ``tau`` searched from frame ``start``."""
    i = max(int(min(np.searchsorted(times, tau - 1e-6, side="left"), times.size - 1)), start)
    j = int(np.searchsorted(times, tau + TOLERANCE_S, side="right"))
    hi = float(signal[i:max(j, i + 1)].max())
    if i <= start:
        return hi
    return (float(signal[start:i].max()) + hi) / 2.0


def crossing_time(signal: np.ndarray, times: np.ndarray, threshold: float,
                  start: int = 0) -> float:
    hit = first_crossing(signal, threshold, start)
    return float(times[hit] if hit is not None else times[-1])


@dataclass(frozen=True)
class Calibration:
    """Per-reference thresholds: ``grasp[r]`` on contact, ``deform[r][cue]``."""

    grasp: tuple[float, ...]
    deform: tuple[dict[str, float], ...]
    source: str  # "defaults" or "k references"


def calibrate(refs: list[tuple[FrameSignals, float, float]]) -> Calibration:
    """Thresholds from references (signals, human t_grasp, human t_deform); see module doc."""
    if not refs:
        return Calibration((DEFAULT_GRASP_CONTACT,), ({"pressure": DEFAULT_DEFORM_PRESSURE},),
                           "defaults")
    grasp, deform = [], []
    for s, tg, td in refs:
        grasp.append(reference_threshold(s.contact, s.times, tg))
        g = s.frame_at(tg)
        deform.append({cue: reference_threshold(s.cue(cue, g), s.times, td, g)
                       for cue in s.cues()})
    return Calibration(tuple(grasp), tuple(deform), f"{len(refs)} references")


def predict(sig: FrameSignals, cal: Calibration, duration_s: float) -> tuple[float, float, str]:
    """(t_grasp_s, t_deform_s, reasoning) for one target."""
    grasp_times = [crossing_time(sig.contact, sig.times, th) for th in cal.grasp]
    t_g = min(float(np.mean(grasp_times)), duration_s)
    g = sig.frame_at(t_g)
    cue = "camera" if all("camera" in r for r in cal.deform) and "camera" in sig.cues() \
        else "pressure"
    deform_times = [crossing_time(sig.cue(cue, g), sig.times, per_ref[cue], g)
                    for per_ref in cal.deform]
    t_d = min(max(float(np.mean(deform_times)), t_g), duration_s)
    reason = (f"heuristic ({cal.source}): both pads in contact at "
              + ", ".join(format_mmss(t, 2) for t in grasp_times)
              + f" (thresholds {', '.join(f'{th:.3f}' for th in cal.grasp)}), mean "
              f"{format_mmss(t_g, 2)}; {cue} cue crossed at "
              + ", ".join(format_mmss(t, 2) for t in deform_times)
              + f", mean {format_mmss(t_d, 2)}")
    return t_g, t_d, reason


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
        """The video's signals, decoded once (the most recently used videos are kept)."""
        with self._lock:
            hit = self._signals.pop(video.sha256, None)
            if hit is not None:
                self._signals[video.sha256] = hit  # now the most recent
        if hit is not None:
            return hit
        if video.meta_path is None:
            raise ValueError(f"{video.path}: the heuristic needs the composite's layout sidecar")
        sig = frame_signals(video.path, Composite.load(video.meta_path))
        with self._lock:
            self._signals[video.sha256] = sig
            while len(self._signals) > SIGNAL_CACHE_VIDEOS:
                self._signals.pop(next(iter(self._signals)))
        return sig

    def generate(self, request: LabelRequest) -> BackendReply:
        refs = [(self.signals(r.video), r.t_grasp_s, r.t_deform_s)
                for r in request.references]
        cal = calibrate(refs)
        t_g, t_d, reason = predict(self.signals(request.target), cal, request.duration_s)
        text = json.dumps({"reasoning": reason, "t_grasp": format_mmss(t_g, 3),
                           "t_deform": format_mmss(t_d, 3)})
        return BackendReply(text, self.model, 0, 0, "STOP")


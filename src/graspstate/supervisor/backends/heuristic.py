"""An offline, deterministic supervisor read from the composite video's pixels (no model).

It is what it says: a two-threshold rule on two signals measured in every composite frame,
not a vision-language model. It needs no network, so it makes the whole pipeline run
offline, and it only reads pixels and frame times, so it runs the same on a real robot's
composite videos.

Signals per frame ``i`` (frame times from the MP4's timestamps):

- ``tactile[i]``: mean over the 32 heatmap cells of the intensity decoded from the cell's
  colour (fraction of the object's colour scale, :func:`graspstate.video.decode_heatmap`);
- ``change[i, g]``: mean absolute grey-level difference (0..1) of the camera panel between
  frame ``i`` and frame ``g``, after 4x4 box averaging (to mute compression noise).

Rule: ``t_grasp`` is the first frame with ``tactile >= theta_grasp`` (contact pressure means
no gap is left between finger and object); ``t_deform`` is the first frame at or after the
grasp frame ``g`` with ``signal >= theta_deform``, where the signal is either the camera change
since the grasp (the object's outline moving once it is held) or the tactile level.

Calibration on k human-annotated references: a reference's level for an event at time
``tau`` is the mid-point of the signal between the last frame before ``tau`` and the first at
or after it; thresholds are the median over references. The deformation signal is chosen by
leave-one-out error on the references when k >= 2 (camera change when tied); with k = 1 it
is the camera change. With k = 0 the documented defaults apply: ``theta_grasp =
DEFAULT_GRASP_LEVEL`` above the first frame's level and ``theta_deform =
DEFAULT_DEFORM_CHANGE`` of camera change since the grasp.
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

MODEL = "frames-v1"
DEFAULT_GRASP_LEVEL = 0.03
DEFAULT_DEFORM_CHANGE = 0.02
BOX = 4
SIGNALS = ("camera", "tactile")


@dataclass(frozen=True)
class FrameSignals:
    times: np.ndarray      # (F,) s
    tactile: np.ndarray    # (F,) in [0, 1]
    gray: np.ndarray | None  # (F, h, w) box-averaged camera grey levels in [0, 1]

    def change_since(self, g: int) -> np.ndarray:
        """Camera change (F,) against frame ``g``; zeros without a camera."""
        if self.gray is None:
            return np.zeros_like(self.times)
        return np.abs(self.gray - self.gray[g]).mean(axis=(1, 2))

    def frame_at(self, t_s: float) -> int:
        """Index of the first frame at or after ``t_s`` (the last frame if none)."""
        return int(min(np.searchsorted(self.times, t_s - 1e-6, side="left"),
                       self.times.size - 1))


def _box(gray: np.ndarray, b: int) -> np.ndarray:
    h, w = (gray.shape[0] // b) * b, (gray.shape[1] // b) * b
    return gray[:h, :w].reshape(h // b, b, w // b, b).mean(axis=(1, 3))


def frame_signals(video: str | Path, composite: Composite) -> FrameSignals:
    """Decode a composite MP4 into the heuristic's per-frame signals."""
    times, tactile, gray = [], [], []
    for t, frame in iter_frames(video):
        times.append(t)
        tactile.append(float(decode_heatmap(frame, composite.layout).mean()))
        cam = camera_region(frame, composite.layout)
        if cam is not None:
            g = cam.astype(np.float64) @ np.array([0.299, 0.587, 0.114]) / 255.0
            gray.append(_box(g, BOX))
    return FrameSignals(np.asarray(times), _smooth(np.asarray(tactile)),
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
    grasp_level: float
    grasp_relative: bool      # level is above the first frame's (defaults) or absolute
    deform_signal: str        # "camera" or "tactile"
    deform_level: float
    source: str               # "defaults" or "k references"


def _deform_series(sig: FrameSignals, kind: str, g: int) -> np.ndarray:
    return sig.change_since(g) if kind == "camera" else sig.tactile


def calibrate(refs: list[tuple[FrameSignals, float, float]]) -> Calibration:
    """Thresholds from references (signals, human t_grasp, human t_deform); see module doc."""
    if not refs:
        return Calibration(DEFAULT_GRASP_LEVEL, True, "camera", DEFAULT_DEFORM_CHANGE,
                           "defaults")
    grasp = [crossing_level(s.tactile, s.frame_at(tg)) for s, tg, _ in refs]
    levels: dict[str, list[float]] = {k: [] for k in SIGNALS}
    for s, tg, td in refs:
        g = s.frame_at(tg)
        for kind in SIGNALS:
            levels[kind].append(crossing_level(_deform_series(s, kind, g), s.frame_at(td)))
    has_camera = all(s.gray is not None for s, _, _ in refs)
    kinds = [k for k in SIGNALS if has_camera or k != "camera"]
    choice = kinds[0]
    if len(refs) >= 2 and len(kinds) > 1:
        loo = {kind: 0.0 for kind in kinds}
        for i, (s, tg, td) in enumerate(refs):
            g = s.frame_at(tg)
            for kind in kinds:
                theta = float(np.median([v for j, v in enumerate(levels[kind]) if j != i]))
                hit = first_crossing(_deform_series(s, kind, g), theta, g)
                t_hat = s.times[hit] if hit is not None else s.times[-1]
                loo[kind] += abs(float(t_hat) - td)
        choice = min(kinds, key=lambda k: (loo[k], kinds.index(k)))
    return Calibration(float(np.median(grasp)), False, choice,
                       float(np.median(levels[choice])), f"{len(refs)} references")


def predict(sig: FrameSignals, cal: Calibration, duration_s: float) -> tuple[float, float, str]:
    """(t_grasp_s, t_deform_s, reasoning) for one target."""
    theta_g = cal.grasp_level + (sig.tactile[0] if cal.grasp_relative else 0.0)
    g = first_crossing(sig.tactile, theta_g)
    if g is None:
        t = min(float(sig.times[-1]), duration_s)
        return t, t, (f"tactile level never reached {theta_g:.3f}: no grasp seen; both times "
                      "set to the end")
    series = _deform_series(sig, cal.deform_signal, g)
    d = first_crossing(series, cal.deform_level, g)
    t_g = min(float(sig.times[g]), duration_s)
    t_d = min(float(sig.times[d]), duration_s) if d is not None else duration_s
    what = "camera change since the grasp" if cal.deform_signal == "camera" else "tactile level"
    reason = (f"heuristic ({cal.source}): tactile level {sig.tactile[g]:.3f} >= {theta_g:.3f} "
              f"first at frame {g}; {what} "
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


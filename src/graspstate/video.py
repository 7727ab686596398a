"""The Supervisor Generator's input video (paper §III-A, Fig. 4): camera | tactile heatmap.

Each composite frame is, top to bottom and left to right::

    +------------------------------------------------------------+
    | header: frame index, time MM:SS.s, force step and force    |   HEADER_PX high
    +---------------------------+--------------------------------+
    | hand-camera frame         |  L 4x4 heatmap  R 4x4 heatmap  |
    | (absent if no camera)     |  + colour bar 0 .. vmax        |
    +---------------------------+--------------------------------+

The heatmap shows per-taxel z displacement ``d = max(z - baseline, 0)`` (the paper's push
direction), taxel 1 top-left, row by row, coloured with cmocean ``thermal`` on a scale
``[0, vmax]`` fixed per object (:func:`object_color_scale`) so intensities compare across
that object's trials. Each displayed frame shows the latest tactile sample at or before the
frame's time. Cells are drawn as flat squares, so a cell's centre pixel decodes back to its
value through the colour map (:func:`decode_heatmap`); that is what the offline heuristic
supervisor reads.

The video's timeline is the trial's, ``0 .. duration_s`` (:func:`frame_schedule`): one
frame per camera frame inside the trial (camera frames before 0 or after the last tactile
sample are left out), and heatmap frames at the camera's frame interval wherever the camera
has none, so no tactile sample goes unseen: before the camera's first frame and after its
last one the camera panel is blank ("no camera frame"); in a gap of dropped frames it holds
the last camera frame. Frame times are whole milliseconds, the MP4's time base, and the
header prints exactly the time the video carries.

The header prints the commanded force of the current step with 3 significant digits
(0.05, 0.1, 0.15 N), so steps finer than 0.1 N stay distinguishable.

Next to each MP4 a JSON sidecar (``format_version``) records the layout, the colour scale,
the trial's force steps and the content hashes of the inputs, so a composite is rebuilt only
when its inputs (or the renderer) change.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from graspstate.data.atomic import atomic_write_json, file_lock
from graspstate.data.camera import decoded_frames, iter_frames, read_frame_times, write_mp4
from graspstate.data.store import Dataset
from graspstate.data.trial import Trial
from graspstate.errors import FormatVersionError, InputError
from graspstate.features import tactile_displacement

with warnings.catch_warnings():  # cmocean 4 still passes N= to ListedColormap (matplotlib 3.11)
    warnings.simplefilter("ignore", DeprecationWarning)
    import cmocean

COMPOSITE_FORMAT = "graspstate-composite"
COMPOSITE_FORMAT_VERSION = 1
RENDERER_VERSION = 6  # bump when the drawing or encoding changes, so cached composites are rebuilt
# (6: the MP4 names its colour encoding, see graspstate.data.camera)
HEADER_PX = 28
MAX_CAMERA_HEIGHT_PX = 360  # taller cameras are scaled down (keeps requests small)
NO_CAMERA_HEIGHT_PX = 240
NO_CAMERA_FPS = 15.0
GAP_FACTOR = 1.5  # a camera gap longer than this many frame intervals gets heatmap frames
GRID = 4
COLORBAR_W = 14
PAD = 8
LABEL_PX = 18
LUT_SIZE = 256
_LUT = (np.asarray(cmocean.cm.thermal(np.linspace(0.0, 1.0, LUT_SIZE)))[:, :3] * 255.0
        ).round().astype(np.uint8)


@dataclass(frozen=True)
class CompositeLayout:
    """Pixel geometry of a composite frame (all boxes are ``[x0, y0, width, height]``)."""

    width: int
    height: int
    header: tuple[int, int, int, int]
    camera: tuple[int, int, int, int] | None
    fingers: tuple[tuple[int, int, int, int], tuple[int, int, int, int]]
    cell_px: int
    colorbar: tuple[int, int, int, int]

    def to_json(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_json(cls, obj: dict[str, Any]) -> CompositeLayout:
        cam = obj.get("camera")
        return cls(int(obj["width"]), int(obj["height"]), tuple(obj["header"]),
                   tuple(cam) if cam is not None else None,
                   (tuple(obj["fingers"][0]), tuple(obj["fingers"][1])),
                   int(obj["cell_px"]), tuple(obj["colorbar"]))


def make_layout(camera_hw: tuple[int, int] | None) -> CompositeLayout:
    """Layout for a camera of (height, width) pixels, or heatmap only when None."""
    body_h = camera_hw[0] if camera_hw is not None else NO_CAMERA_HEIGHT_PX
    cam_w = camera_hw[1] if camera_hw is not None else 0
    cell = max(4, (body_h - LABEL_PX - 2 * PAD) // GRID)
    grid_px = cell * GRID
    y0 = HEADER_PX + LABEL_PX + PAD
    x = cam_w + PAD
    left = (x, y0, grid_px, grid_px)
    x += grid_px + PAD
    right = (x, y0, grid_px, grid_px)
    x += grid_px + PAD
    bar = (x, y0, COLORBAR_W, grid_px)
    width = x + COLORBAR_W + 64  # room for the scale labels
    width += width % 2
    height = HEADER_PX + max(body_h, LABEL_PX + 2 * PAD + grid_px)
    height += height % 2
    camera = (0, HEADER_PX, cam_w, body_h) if camera_hw is not None else None
    return CompositeLayout(width, height, (0, 0, width, HEADER_PX), camera, (left, right),
                           cell, bar)


# ------------------------------------------------------------------ pure helpers
def format_mmss(t_s: float, decimals: int = 1) -> str:
    """Seconds to ``MM:SS.s`` (``decimals`` digits after the point), e.g. 75.25 -> 01:15.2."""
    if not np.isfinite(t_s) or t_s < 0:
        raise ValueError(f"time must be finite and >= 0, got {t_s!r}")
    scale = 10 ** decimals
    ticks = round(t_s * scale)
    minutes, rest = divmod(ticks, 60 * scale)
    secs = rest / scale
    width = 3 + decimals if decimals else 2
    return f"{minutes:02d}:{secs:0{width}.{decimals}f}"


def taxel_z_displacement(trial: Trial) -> np.ndarray:
    """Per-taxel z displacement clipped at 0, (N, 2, 16)."""
    return np.clip(tactile_displacement(trial)[:, :, :, 2], 0.0, None)


def object_color_scale(trials: Sequence[Trial], percentile: float = 99.5) -> float:
    """One colour-scale top ``vmax`` for an object: a high percentile of all its taxels.

    The percentile (not the maximum) keeps one spike from washing out every other trial.
    Returns 1.0 when every displacement is 0.
    """
    if not trials:
        raise ValueError("object_color_scale needs at least one trial")
    values = np.concatenate([taxel_z_displacement(t).ravel() for t in trials])
    vmax = float(np.percentile(values, percentile))
    return vmax if vmax > 0 else 1.0


def colorize(values: np.ndarray, vmax: float) -> np.ndarray:
    """Values (...,) on [0, vmax] to thermal RGB (..., 3) uint8 through a 256-entry table."""
    idx = np.clip(np.asarray(values, dtype=np.float64) / vmax, 0.0, 1.0) * (LUT_SIZE - 1)
    return _LUT[np.round(idx).astype(np.int64)]


def decode_colors(rgb: np.ndarray) -> np.ndarray:
    """Inverse of :func:`colorize` up to scale: RGB (..., 3) -> fraction of vmax in [0, 1].

    The nearest table colour in RGB (squared distance) wins; thermal is monotone in
    lightness, so video compression noise moves the answer by only a few table entries.
    """
    px = np.asarray(rgb, dtype=np.float64).reshape(-1, 3)
    d = ((px[:, None, :] - _LUT[None, :, :].astype(np.float64)) ** 2).sum(axis=-1)
    return (d.argmin(axis=1) / (LUT_SIZE - 1)).reshape(np.asarray(rgb).shape[:-1])


def cell_centers(layout: CompositeLayout) -> np.ndarray:
    """Pixel (row, col) of each taxel cell centre, (2, 16, 2), XELA order per finger."""
    out = np.zeros((2, GRID * GRID, 2), dtype=np.int64)
    for f, (x0, y0, _, _) in enumerate(layout.fingers):
        for k in range(GRID * GRID):
            r, c = divmod(k, GRID)
            out[f, k] = (y0 + r * layout.cell_px + layout.cell_px // 2,
                         x0 + c * layout.cell_px + layout.cell_px // 2)
    return out


def decode_heatmap(frame: np.ndarray, layout: CompositeLayout) -> np.ndarray:
    """Taxel intensities (2, 16) in [0, 1] of the colour scale, read from a composite frame.

    Each value is the colour of the mean of a 3x3 patch at the cell's centre.
    """
    centers = cell_centers(layout)
    patches = np.stack([frame[r - 1:r + 2, c - 1:c + 2].reshape(-1, 3).mean(axis=0)
                        for r, c in centers.reshape(-1, 2)])
    return decode_colors(patches).reshape(2, GRID * GRID)


def camera_region(frame: np.ndarray, layout: CompositeLayout) -> np.ndarray | None:
    """The camera part of a composite frame, or None when the composite has no camera."""
    if layout.camera is None:
        return None
    x0, y0, w, h = layout.camera
    return frame[y0:y0 + h, x0:x0 + w]


def read_frames_at(path: str | Path, indices: Sequence[int]) -> list[tuple[float, np.ndarray]]:
    """(time_s, RGB frame) of the frames at ``indices`` (presentation order, as
    :func:`~graspstate.data.camera.iter_frames` counts them), in the order asked.

    Every frame up to the last one asked is decoded (H.264 needs it) but only the asked ones
    are converted to RGB and kept, so memory grows with ``len(indices)``, not the video.
    """
    wanted = sorted({int(i) for i in indices})
    if wanted and wanted[0] < 0:
        raise InputError("frame indices must be >= 0", file=path, field="frame",
                         value=wanted[0])
    got: dict[int, tuple[float, np.ndarray]] = {}
    count = 0
    if wanted:
        with decoded_frames(path) as frames:
            todo = iter(wanted)
            nxt: int | None = next(todo)
            for i, frame in enumerate(frames):
                count = i + 1
                if i == nxt:
                    got[i] = (float(frame.pts * frame.time_base),
                              frame.to_ndarray(format="rgb24"))
                    nxt = next(todo, None)
                    if nxt is None:
                        break
    missing = [i for i in wanted if i not in got]
    if missing:
        raise InputError(f"no frame {missing[0]}: the video has {count} frames", file=path)
    return [got[int(i)] for i in indices]


# -------------------------------------------------------------------- drawing
def _font(size: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    return ImageFont.load_default(size=size)


def header_text(frame_index: int, t_s: float, step: int, n_steps: int,
                force_step_N: float) -> str:
    """The header line: frame index, time, step (1-based) and the step's force (3 s.f.)."""
    return (f"frame {frame_index:04d}   t {format_mmss(t_s)}   step {step + 1:02d}/"
            f"{n_steps:02d}   {force_step_N:.3g} N")


def draw_composite(layout: CompositeLayout, camera: np.ndarray | None, z: np.ndarray,
                   vmax: float, *, frame_index: int, t_s: float, step: int, n_steps: int,
                   force_step_N: float, units: str) -> np.ndarray:
    """One composite frame (H, W, 3) uint8; ``z`` is (2, 16) clipped z displacement.

    With a camera panel in the layout, ``camera=None`` draws it blank with the words
    "no camera frame" (a time before the camera's first frame or after its last)."""
    img = np.zeros((layout.height, layout.width, 3), dtype=np.uint8)
    img[:] = 24
    if layout.camera is not None and camera is not None:
        x0, y0, w, h = layout.camera
        if camera.shape[:2] != (h, w):
            raise ValueError(f"camera frame is {camera.shape[:2]}, layout expects {(h, w)}")
        img[y0:y0 + h, x0:x0 + w] = camera
    colors = colorize(z, vmax)  # (2, 16, 3)
    c = layout.cell_px
    for f, (x0, y0, _, _) in enumerate(layout.fingers):
        grid = colors[f].reshape(GRID, GRID, 3)
        img[y0:y0 + GRID * c, x0:x0 + GRID * c] = np.repeat(np.repeat(grid, c, 0), c, 1)
    bx, by, bw, bh = layout.colorbar
    ramp = _LUT[np.linspace(LUT_SIZE - 1, 0, bh).round().astype(np.int64)]
    img[by:by + bh, bx:bx + bw] = ramp[:, None, :]
    pil = Image.fromarray(img)
    draw = ImageDraw.Draw(pil)
    small = _font(12)
    if layout.camera is not None and camera is None:
        x0, y0, w, h = layout.camera
        left, top, right, bottom = draw.textbbox((0, 0), "no camera frame", font=small)
        draw.text((x0 + (w - right + left) // 2, y0 + (h - bottom + top) // 2), "no camera frame",
                  fill=(150, 150, 150), font=small)
    for f, name in enumerate(("L", "R")):
        x0, y0, w, _ = layout.fingers[f]
        draw.text((x0 + w // 2 - 4, y0 - LABEL_PX), name, fill=(235, 235, 235), font=small)
    unit = "counts" if units == "raw_counts" else "disp"
    draw.text((bx + bw + 3, by - 2), f"{vmax:.3g}", fill=(235, 235, 235), font=small)
    draw.text((bx + bw + 3, by + bh - 12), "0", fill=(235, 235, 235), font=small)
    draw.text((bx + bw + 3, by + bh // 2 - 6), unit, fill=(235, 235, 235), font=small)
    header = header_text(frame_index, t_s, step, n_steps, force_step_N)
    draw.rectangle((*layout.header[:2], layout.width, HEADER_PX), fill=(0, 0, 0))
    draw.text((6, 5), header, fill=(255, 255, 255), font=_font(16))
    return np.asarray(pil)


# ---------------------------------------------------------------- composites
@dataclass(frozen=True)
class Composite:
    """A composite video on disk and what it was made from."""

    video_path: Path
    meta_path: Path
    layout: CompositeLayout
    vmax: float
    fps: float
    n_frames: int
    duration_s: float
    video_sha256: str
    force_steps_N: tuple[float, ...] = ()  # the trial's commanded force per step

    @classmethod
    def load(cls, meta_path: str | Path) -> Composite:
        meta_path = Path(meta_path)
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"cannot read composite metadata: {exc}", file=meta_path) from exc
        if meta.get("format") != COMPOSITE_FORMAT:
            raise InputError("not a composite sidecar", file=meta_path, field="format",
                             value=meta.get("format"), has_value=True)
        if meta.get("format_version") != COMPOSITE_FORMAT_VERSION:
            raise FormatVersionError(
                f"{meta_path}: format_version={meta.get('format_version')!r}: this graspstate "
                f"reads composite format_version {COMPOSITE_FORMAT_VERSION}; rebuild with "
                "`graspstate video --force`")
        return cls(meta_path.with_suffix(".mp4"), meta_path,
                   CompositeLayout.from_json(meta["layout"]), float(meta["vmax"]),
                   float(meta["fps"]), int(meta["n_frames"]), float(meta["duration_s"]),
                   str(meta["video_sha256"]),
                   tuple(float(f) for f in meta.get("force_steps_N", ())))


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def trial_content_hash(trial: Trial) -> str:
    """Hash of what a composite depends on: samples, force steps, units and camera bytes."""
    h = hashlib.sha256()
    for arr in (trial.time_s, trial.force_N, trial.step, trial.tactile):
        h.update(np.ascontiguousarray(arr).tobytes())
    h.update(json.dumps([list(trial.force_steps_N), trial.tactile_units]).encode())
    if trial.camera_path is not None:
        h.update(file_sha256(trial.camera_path).encode())
    return h.hexdigest()


def camera_panel_size(camera_hw: tuple[int, int]) -> tuple[int, int]:
    """(height, width) of the camera panel: the camera's, scaled down to at most
    ``MAX_CAMERA_HEIGHT_PX`` high (aspect kept, even sizes)."""
    h, w = camera_hw
    scale = min(1.0, MAX_CAMERA_HEIGHT_PX / h)
    return (max(2, round(h * scale / 2) * 2), max(2, round(w * scale / 2) * 2))


def fit_camera(frame: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """A camera frame at the panel size (bilinear resize only when the size differs)."""
    if frame.shape[:2] == size:
        return frame
    return np.asarray(Image.fromarray(frame).resize((size[1], size[0]), Image.BILINEAR))


def _estimate_fps(times: np.ndarray) -> float:
    if times.size < 2:
        return NO_CAMERA_FPS
    dt = float(np.median(np.diff(times)))
    return round(float(np.clip(1.0 / dt, 1.0, 120.0)), 3) if dt > 0 else NO_CAMERA_FPS


def _ms(t: np.ndarray) -> np.ndarray:
    """Times rounded to whole milliseconds (the composite MP4's time base)."""
    return np.round(np.asarray(t, dtype=np.float64) * 1000.0) / 1000.0


def frame_schedule(camera_times: np.ndarray | None, duration_s: float
                   ) -> tuple[np.ndarray, np.ndarray, float]:
    """The composite's frames over the trial ``0 .. duration_s``: (times (F,) in whole ms,
    camera frame shown (F,) as an index into ``camera_times`` or -1 for none, fps).

    Camera frames outside the trial are left out (and one that falls on the same
    millisecond as the one before it). Where the camera leaves more than ``GAP_FACTOR``
    frame intervals uncovered (before its first frame, between two frames, after its last),
    frames are added every interval: -1 before the first and after the last camera frame,
    the previous camera frame inside a gap. Without a camera: every ``1 / NO_CAMERA_FPS``
    from 0. Raises ValueError when no camera frame lies inside the trial.
    """
    end = float(_ms(np.array([duration_s]))[0])
    if camera_times is None:
        fps = NO_CAMERA_FPS
        times = _ms(np.arange(0.0, end + 1e-9, 1.0 / fps))
        return times, np.full(times.size, -1, dtype=np.int64), fps
    cam = _ms(camera_times)
    keep = (cam >= 0.0) & (cam <= end)
    idx = np.flatnonzero(keep)
    if idx.size:
        idx = idx[np.r_[True, np.diff(cam[idx]) > 0]]
    if idx.size == 0:
        raise ValueError(f"no camera frame lies inside the trial (camera {cam[0]:.3f} .. "
                         f"{cam[-1]:.3f} s, trial 0 .. {end:.3f} s)")
    fps = _estimate_fps(cam[idx])
    dt = 1.0 / fps
    t_parts: list[np.ndarray] = []
    i_parts: list[np.ndarray] = []

    def fill(start: float, stop: float, shown: int) -> None:
        t = _ms(np.arange(start, stop, dt))
        t_parts.append(t)
        i_parts.append(np.full(t.size, shown, dtype=np.int64))

    first, last = cam[idx[0]], cam[idx[-1]]
    if first > GAP_FACTOR * dt:
        fill(0.0, first - dt / 2, -1)
    for a, b in itertools.pairwise(idx):
        t_parts.append(cam[a:a + 1])
        i_parts.append(np.array([a]))
        if cam[b] - cam[a] > GAP_FACTOR * dt:
            fill(cam[a] + dt, cam[b] - dt / 2, int(a))
    t_parts.append(cam[idx[-1]:idx[-1] + 1])
    i_parts.append(idx[-1:])
    if end - last > GAP_FACTOR * dt:
        fill(last + dt, end + 1e-9, -1)
    return np.concatenate(t_parts), np.concatenate(i_parts), fps


def composite_frames(trial: Trial, vmax: float) -> tuple[CompositeLayout, np.ndarray, float,
                                                          Iterator[np.ndarray]]:
    """(layout, frame times, fps, lazy iterator of composite frames) for one trial; the
    frames are those of :func:`frame_schedule`."""
    z = taxel_z_displacement(trial)
    camera_path = trial.camera_path
    size: tuple[int, int] | None = None
    if camera_path is not None:
        cam_times = read_frame_times(camera_path, decode_check=False)  # decoded below
        if cam_times.size == 0:
            raise InputError("camera video has no frames", file=camera_path)
        try:
            times, shown, fps = frame_schedule(cam_times, trial.duration_s)
        except ValueError as exc:
            raise InputError(f"{exc}: are the camera's frame times on the trial's clock?",
                             file=camera_path) from None
        first = next(iter_frames(camera_path))[1]
        size = camera_panel_size(first.shape[:2])
        layout = make_layout(size)
    else:
        times, shown, fps = frame_schedule(None, trial.duration_s)
        layout = make_layout(None)

    def camera_frames() -> Iterator[np.ndarray | None]:
        """The camera frame (fitted to the panel) for each scheduled frame, decoding once."""
        if camera_path is None or size is None:
            yield from (None for _ in shown)
            return
        with decoded_frames(camera_path) as decoded:
            k, current = -1, None
            for want in shown:
                if want < 0:
                    yield None
                    continue
                while k < want:
                    frame = next(decoded, None)
                    if frame is None:
                        raise InputError(f"camera frame {want} could not be decoded",
                                         file=camera_path)
                    k += 1
                    if k == want:
                        current = fit_camera(frame.to_ndarray(format="rgb24"), size)
                yield current

    def frames() -> Iterator[np.ndarray]:
        for i, (t, cam) in enumerate(zip(times, camera_frames(), strict=True)):
            j = int(np.clip(np.searchsorted(trial.time_s, t + 1e-9, side="right") - 1, 0,
                            trial.n_samples - 1))
            step = int(trial.step[j])
            yield draw_composite(layout, cam, z[j], vmax, frame_index=i, t_s=float(t),
                                 step=step, n_steps=len(trial.force_steps_N),
                                 force_step_N=trial.force_steps_N[step],
                                 units=trial.tactile_units)

    return layout, times, fps, frames()


def write_composite(trial: Trial, out_dir: str | Path, vmax: float, *,
                    force: bool = False) -> Composite:
    """Write ``out_dir/<trial_id>.mp4`` and its ``.json`` sidecar; reuse them if up to date.

    Up to date means: same renderer version, same colour scale and same input content hash.
    Builds of one composite are serialised by a lock file (``.<trial_id>.lock``), so two
    processes never pair one's video with the other's sidecar.
    """
    out_dir = Path(out_dir)
    content = trial_content_hash(trial)
    with file_lock(out_dir / f".{trial.trial_id}.lock"):
        return _write_composite_locked(trial, out_dir, vmax, content, force=force)


def _write_composite_locked(trial: Trial, out_dir: Path, vmax: float, content: str, *,
                            force: bool) -> Composite:
    video = out_dir / f"{trial.trial_id}.mp4"
    meta_path = out_dir / f"{trial.trial_id}.json"
    if not force and meta_path.is_file() and video.is_file():
        try:
            meta = json.loads(meta_path.read_text(encoding="utf-8"))
        except (OSError, json.JSONDecodeError):
            meta = {}
        if (meta.get("format_version") == COMPOSITE_FORMAT_VERSION
                and meta.get("renderer_version") == RENDERER_VERSION
                and meta.get("input_sha256") == content
                and meta.get("vmax") == float(vmax)
                and meta.get("video_sha256") == file_sha256(video)):
            return Composite.load(meta_path)
    layout, times, fps, frames = composite_frames(trial, vmax)
    write_mp4(video, frames, times, fps=fps)
    written_times = read_frame_times(video, decode_check=False)  # just written
    meta = {
        "format": COMPOSITE_FORMAT,
        "format_version": COMPOSITE_FORMAT_VERSION,
        "renderer_version": RENDERER_VERSION,
        "object": trial.object,
        "trial_id": trial.trial_id,
        "vmax": float(vmax),
        "tactile_units": trial.tactile_units,
        "force_steps_N": list(trial.force_steps_N),
        "fps": fps,
        "n_frames": int(written_times.size),
        "duration_s": trial.duration_s,
        "layout": layout.to_json(),
        "input_sha256": content,
        "video_sha256": file_sha256(video),
    }
    atomic_write_json(meta_path, meta)
    return Composite.load(meta_path)


def composite_dir(dataset: Dataset, obj: str) -> Path:
    """Where an object's composites live: ``DS/_cache/composite/<object>/``."""
    return dataset.cache_dir("composite") / obj


def ensure_composites(dataset: Dataset, obj: str, *, force: bool = False,
                      advance: Any = None) -> dict[str, Composite]:
    """Composite of every trial of ``obj`` (built or reused), keyed by trial id.

    The colour scale is computed over all the object's trials (:func:`object_color_scale`).
    """
    trials = list(dataset.trials(obj))
    if not trials:
        raise InputError("object has no trials", file=dataset.root, field="object", value=obj)
    vmax = object_color_scale(trials)
    out: dict[str, Composite] = {}
    for trial in trials:
        out[trial.trial_id] = write_composite(trial, composite_dir(dataset, obj), vmax,
                                              force=force)
        if advance is not None:
            advance(1)
    return out

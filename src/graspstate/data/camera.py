"""Hand-camera video: H.264 MP4 via PyAV, with frame times on the trial's clock.

Frame times are the frames' presentation timestamps, kept at millisecond resolution
(stream and codec time base 1/1000 s), so ``read_frame_times(write_mp4(...))`` returns the
times given to :func:`write_mp4` rounded to the millisecond. The first frame may start
later than 0; the trial's ``time_s`` and these times share one clock.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterable, Iterator
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np

from graspstate.data.atomic import FILE_MODE, durable_replace, fsync_file
from graspstate.errors import InputError

TIME_BASE = Fraction(1, 1000)


def write_mp4(path: str | Path, frames: Iterable[np.ndarray], times_s: Iterable[float], *,
              fps: float = 15.0, crf: int = 20) -> Path:
    """Encode RGB frames (H, W, 3) uint8 at the given times to a browser-playable MP4.

    Written to a temp file and renamed, so ``path`` is never half written. Even sizes are
    required by yuv420p; odd sizes are padded by one pixel of edge.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".mp4", dir=path.parent)
    os.close(fd)
    try:
        _encode(tmp, frames, times_s, fps=fps, crf=crf)
        os.chmod(tmp, FILE_MODE)
        fsync_file(tmp)
        durable_replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


# What the RGB -> yuv420p conversion (swscale's default) produces, written into the stream so
# players and VLM front ends decode it back the same way: BT.601 matrix, limited ("MPEG")
# range, from sRGB input (BT.709 primaries, the sRGB transfer curve). Untagged, a player
# guesses, and many guess BT.709 for the matrix, which shifts every colour slightly.
AVCOL_PRI_BT709 = 1
AVCOL_TRC_IEC61966_2_1 = 13
AVCOL_SPC_SMPTE170M = 6
AVCOL_RANGE_MPEG = 1


def _tag_colour(codec_context: Any) -> None:
    codec_context.color_primaries = AVCOL_PRI_BT709
    codec_context.color_trc = AVCOL_TRC_IEC61966_2_1
    codec_context.colorspace = AVCOL_SPC_SMPTE170M
    codec_context.color_range = AVCOL_RANGE_MPEG


def _encode(target: str, frames: Iterable[np.ndarray], times_s: Iterable[float], *,
            fps: float, crf: int) -> None:
    # faststart: the index (moov) goes first, so a browser can start playing before the end.
    container = av.open(target, mode="w", format="mp4", options={"movflags": "+faststart"})
    stream = None
    last_pts = -1
    count = 0
    try:
        for frame, t in zip(frames, times_s, strict=True):
            arr = np.ascontiguousarray(frame, dtype=np.uint8)
            if arr.ndim != 3 or arr.shape[2] != 3:
                raise ValueError(f"frames must be (H, W, 3) RGB, got shape {arr.shape}")
            h, w = arr.shape[:2]
            if h % 2 or w % 2:
                arr = np.pad(arr, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
            if stream is None:
                stream = container.add_stream("libx264", rate=Fraction(fps).limit_denominator(1000))
                stream.width, stream.height = arr.shape[1], arr.shape[0]
                stream.pix_fmt = "yuv420p"
                _tag_colour(stream.codec_context)
                stream.time_base = TIME_BASE
                stream.codec_context.time_base = TIME_BASE
                # mbtree=0: x264's macroblock-tree rate control was seen to give different
                # bytes for the same frames (depending on leftover memory); identical frames
                # must encode identically, since caches key on video content hashes.
                stream.options = {"crf": str(crf), "preset": "veryfast", "tune": "stillimage",
                                  "x264-params": "mbtree=0"}
            pts = round(float(t) * 1000)
            if pts <= last_pts:
                raise ValueError(f"frame times must increase by at least 1 ms (frame {count})")
            last_pts = pts
            vf = av.VideoFrame.from_ndarray(arr, format="rgb24")
            vf.pts = pts
            vf.time_base = TIME_BASE
            for packet in stream.encode(vf):
                container.mux(packet)
            count += 1
        if stream is None:
            raise ValueError("no frames to write")
        for packet in stream.encode():
            container.mux(packet)
    finally:
        container.close()


def _open_video(path: str | Path) -> Any:
    """The container, open, with a video stream; else an InputError naming the file."""
    try:
        container = av.open(str(path))
    except (av.error.FFmpegError, OSError) as exc:
        raise InputError(f"cannot open video: {exc}", file=path) from exc
    if not container.streams.video:
        container.close()
        raise InputError("no video stream", file=path)
    return container


def _decode_error(path: str | Path, exc: Exception, decoded: int) -> InputError:
    return InputError(f"cannot decode video after {decoded} frame(s), is it cut off or "
                      f"damaged? {exc}", file=path)


def _checked(frames: Iterator[av.VideoFrame], path: str | Path) -> Iterator[av.VideoFrame]:
    """``frames``, with a PyAV error while decoding turned into an InputError naming
    ``path`` (a cut-off or damaged file is the user's input, not a bug)."""
    decoded = 0
    while True:
        try:
            frame = next(frames)
        except StopIteration:
            return
        except av.error.FFmpegError as exc:
            raise _decode_error(path, exc, decoded) from exc
        decoded += 1
        yield frame


@contextlib.contextmanager
def decoded_frames(path: str | Path) -> Iterator[Iterator[av.VideoFrame]]:
    """The video's decoded frames (PyAV's, not yet converted) in presentation order; an
    unreadable file, one without a video stream or one that fails to decode (cut off,
    damaged) is an InputError naming it."""
    with _open_video(path) as container:
        yield _checked(container.decode(video=0), path)


def iter_frames(path: str | Path) -> Iterator[tuple[float, np.ndarray]]:
    """Yield (time_s, RGB frame) in presentation order."""
    with decoded_frames(path) as frames:
        for frame in frames:
            yield float(frame.pts * frame.time_base), frame.to_ndarray(format="rgb24")


def read_mp4(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """All frames (F, H, W, 3) uint8 and their times (F,) in seconds."""
    times, frames = [], []
    for t, f in iter_frames(path):
        times.append(t)
        frames.append(f)
    if not frames:
        raise InputError("video has no frames", file=path)
    return np.stack(frames), np.asarray(times)


def read_frame_times(path: str | Path, *, decode_check: bool = True) -> np.ndarray:
    """Frame times (F,) in seconds, from the packets' headers; the file is checked whole.

    Every packet is read (not decoded): one cut short, or fewer packets than the file's
    index lists, is a cut-off file. With ``decode_check`` (the default, what an import
    needs) the first frame and the last keyframe interval (the last frame and every frame
    it depends on) are decoded too, so a file the decoder rejects is found now, not when a
    video is built from it. Callers that decode the whole file anyway pass False. Any of
    these is an InputError naming the file.
    """
    with _open_video(path) as container:
        stream = container.streams.video[0]
        pts: list[int] = []
        packets = 0
        last_key = (0, None)  # (packet index, pts) of the last keyframe
        try:
            for packet in container.demux(stream):
                if packet.size == 0 and packet.pts is None:
                    continue  # the demuxer's end-of-stream packet
                if packet.is_corrupt:
                    raise InputError(f"video is cut off or damaged: frame {packets + 1} of "
                                     f"{stream.frames or '?'} is incomplete", file=path)
                if packet.is_keyframe:
                    last_key = (packets, packet.pts)
                if packet.pts is not None:
                    pts.append(packet.pts)
                packets += 1
        except av.error.FFmpegError as exc:
            raise InputError(f"cannot read video: {exc}", file=path) from exc
        if stream.frames and packets < stream.frames:
            raise InputError(f"video is cut off: its index lists {stream.frames} frames, the "
                             f"file holds {packets}", file=path)
        time_base = float(stream.time_base)
    if decode_check and packets:
        _decode_ends(path, *last_key)
    return np.asarray(sorted(pts), dtype=np.float64) * time_base


def _decode_ends(path: str | Path, last_key_index: int, last_key_pts: int | None) -> None:
    """Decode the first frame and, from the last keyframe on, every frame to the end."""
    with _open_video(path) as container:
        stream = container.streams.video[0]
        if last_key_index > 0 and last_key_pts is not None:
            if next(_checked(container.decode(stream), path), None) is None:
                raise InputError("the video's first frame cannot be decoded", file=path)
            try:
                container.seek(last_key_pts, stream=stream)
            except av.error.FFmpegError as exc:
                raise InputError(f"cannot seek in video: {exc}", file=path) from exc
        decoded = sum(1 for _ in _checked(container.decode(stream), path))
        if decoded == 0:
            raise InputError("no frame of the video can be decoded", file=path)

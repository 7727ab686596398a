"""Composite video edge cases: the colour scale and bar, the timeline's boundaries, the header's
frame index and what makes a cached composite reusable (docs/supervisor.md, graspstate.video)."""

from __future__ import annotations

from fractions import Fraction
from pathlib import Path

import av
import cmocean
import numpy as np
import pytest

from graspstate.data.camera import read_frame_times, read_mp4, write_mp4
from graspstate.features import tactile_displacement
from graspstate.video import (
    NO_CAMERA_FPS,
    colorize,
    decode_colors,
    draw_composite,
    file_sha256,
    frame_schedule,
    make_layout,
    object_color_scale,
    write_composite,
)

from .synthetic import make_trial


def _grey_camera(path: Path, times: np.ndarray, level) -> Path:
    """A 96 x 128 camera whose frame ``i`` is a flat grey ``level(i)``."""
    frames = [np.full((96, 128, 3), level(i), np.uint8) for i in range(times.size)]
    return write_mp4(path, frames, times, fps=10)


def _panel(frame: np.ndarray, layout) -> np.ndarray:
    x0, y0, w, h = layout.camera
    return frame[y0:y0 + h, x0:x0 + w].astype(float)


# ----------------------------------------------------------------- colour scale and bar
def test_colour_scale_is_the_99_5th_percentile_of_all_the_objects_taxels(tmp_path: Path) -> None:
    trials = [make_trial(tmp_path, "cup", f"t{i}", contact_step=3 + i, deform_step=8, seed=i,
                         camera=False) for i in range(2)]
    values = np.concatenate([np.clip(tactile_displacement(t)[:, :, :, 2], 0.0, None).ravel()
                             for t in trials])
    assert np.percentile(values, 99.0) != np.percentile(values, 99.5)  # the data tell them apart
    assert object_color_scale(trials) == pytest.approx(np.percentile(values, 99.5), rel=1e-12)


def test_a_trial_without_any_displacement_gets_the_scale_one(tmp_path: Path) -> None:
    trial = make_trial(tmp_path, "cup", "idle", contact_step=3, deform_step=8, seed=0,
                       camera=False)
    trial.tactile = np.full_like(trial.tactile, 1000.0)  # never touched
    assert object_color_scale([trial]) == 1.0


def test_colorize_picks_the_nearest_of_its_256_colours() -> None:
    # decoding a colour back (what the heuristic supervisor reads) is off by at most half a
    # table step; rounding down would bias every value by up to a whole step
    values = np.linspace(0.0, 7.0, 2001)
    back = decode_colors(colorize(values, 7.0))
    assert np.abs(back - values / 7.0).max() <= 0.5 / 255 + 1e-12


def test_the_colour_bar_runs_from_vmax_at_the_top_to_zero_at_the_bottom() -> None:
    layout = make_layout(None)
    img = draw_composite(layout, None, np.zeros((2, 16)), 1.0, frame_index=0, t_s=0.0, step=0,
                         n_steps=1, force_step_N=0.1, units="raw_counts")
    bx, by, bw, bh = layout.colorbar
    column = img[by:by + bh, bx + bw // 2].astype(float)
    top, bottom = (np.asarray(cmocean.cm.thermal(v))[:3] * 255 for v in (1.0, 0.0))
    assert np.abs(column[0] - top).max() <= 2.0      # the label "vmax" sits at the top
    assert np.abs(column[-1] - bottom).max() <= 2.0  # and "0" at the bottom
    assert np.all(np.diff(decode_colors(column)) <= 0)  # from vmax down to 0, in order


# ----------------------------------------------------------------------- the timeline
def test_camera_frames_within_one_millisecond_are_one_frame() -> None:
    cam = np.r_[0.0, 0.1, 0.1004, 0.2 + 0.1 * np.arange(9)]  # a camera on a µs clock
    times, shown, _ = frame_schedule(cam, 1.0)
    assert np.all(np.diff(times) > 0)
    assert 2 not in shown and 1 in shown


def _write_us_camera(path: Path, times: np.ndarray) -> Path:
    """A camera MP4 on a microsecond clock (time base 1/1e6), frame ``i`` grey ``60 + 5 i``."""
    tb = Fraction(1, 1_000_000)
    with av.open(str(path), mode="w", format="mp4") as c:
        s = c.add_stream("libx264", rate=10)
        s.width, s.height, s.pix_fmt = 128, 96, "yuv420p"
        s.time_base = tb
        s.codec_context.time_base = tb
        for i, t in enumerate(times):
            vf = av.VideoFrame.from_ndarray(np.full((96, 128, 3), 60 + 5 * i, np.uint8),
                                            format="rgb24")
            vf.pts, vf.time_base = round(t * 1_000_000), tb
            for p in s.encode(vf):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


def test_a_composite_builds_from_a_camera_with_two_frames_in_one_millisecond(
        tmp_path: Path) -> None:
    trial = make_trial(tmp_path, "cup", "us", contact_step=1, deform_step=2, seed=7,
                       n_steps=4, camera=False)
    cam_times = np.r_[0.1, 0.1004, 0.2 + 0.1 * np.arange(13)]
    trial.camera_path = _write_us_camera(tmp_path / "us.mp4", cam_times)
    comp = write_composite(trial, tmp_path / "out", 600.0)
    times = read_frame_times(comp.video_path)
    assert np.all(np.diff(times) > 0) and comp.n_frames == times.size


def test_a_camera_starting_within_one_and_a_half_intervals_gets_no_blank_frames() -> None:
    dt = 0.1
    times, shown, fps = frame_schedule(0.12 + dt * np.arange(10), 1.05)
    assert fps == pytest.approx(1 / dt)
    assert times[0] == pytest.approx(0.12) and shown[0] == 0 and -1 not in shown
    # a later start (more than 1.5 intervals uncovered) does get heatmap-only frames
    times, shown, _ = frame_schedule(0.16 + dt * np.arange(9), 1.05)
    assert times[0] == 0.0 and shown[0] == -1


def test_added_frames_keep_half_an_interval_from_the_camera_frames() -> None:
    dt = 0.1
    cam = np.r_[1.53 + dt * np.arange(5)]  # starts late: heatmap frames from 0
    times, shown, _ = frame_schedule(cam, 1.95)
    assert times[0] == 0.0 and shown[0] == -1
    assert np.diff(times).min() >= dt / 2 - 1e-9
    gap = np.r_[dt * np.arange(6), 1.03 + dt * np.arange(9)]  # dropped frames 0.5 .. 1.03 s
    times, shown, _ = frame_schedule(gap, 1.9)
    assert np.diff(times).min() >= dt / 2 - 1e-9
    assert set(shown[(times > 0.5) & (times < 1.03)].tolist()) == {5}  # the held frame


def test_without_a_camera_the_last_frame_is_at_the_trials_end(tmp_path: Path) -> None:
    times, shown, fps = frame_schedule(None, 1.6)  # 24 frame intervals exactly
    assert fps == NO_CAMERA_FPS and times[-1] == 1.6 and times.size == 25
    assert set(shown.tolist()) == {-1}
    trial = make_trial(tmp_path, "cup", "short", contact_step=1, deform_step=2, seed=3,
                       n_steps=4, camera=False)
    assert trial.duration_s == pytest.approx(1.6)
    written = read_frame_times(write_composite(trial, tmp_path / "out", 600.0).video_path)
    assert written[-1] == pytest.approx(trial.duration_s, abs=1e-3)  # the last sample is seen


# ------------------------------------------------------------------- the header
def test_the_header_numbers_the_frames_from_zero_as_the_video_does(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import graspstate.video as video

    trial = make_trial(tmp_path, "cup", "idx", contact_step=1, deform_step=2, seed=4,
                       n_steps=4)
    shown: list[int] = []
    real = video.header_text

    def spy(frame_index: int, *args: object) -> str:
        shown.append(frame_index)
        return real(frame_index, *args)

    monkeypatch.setattr(video, "header_text", spy)
    comp = write_composite(trial, tmp_path / "out", 600.0)
    assert shown == list(range(comp.n_frames))  # read_frames_at counts from 0 too


def test_the_header_prints_the_force_of_the_current_step(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import graspstate.video as video

    trial = make_trial(tmp_path, "cup", "force", contact_step=1, deform_step=2, seed=5,
                       n_steps=4, camera=False)
    trial.force_steps_N = (0.05, 0.1, 0.15, 0.2)
    seen: list[tuple[float, int, float]] = []
    real = video.header_text

    def spy(frame_index: int, t_s: float, step: int, n_steps: int, force: float) -> str:
        seen.append((t_s, step, force))
        return real(frame_index, t_s, step, n_steps, force)

    monkeypatch.setattr(video, "header_text", spy)
    write_composite(trial, tmp_path / "out", 600.0)
    for t_s, step, force in seen:
        j = max(int(np.searchsorted(trial.time_s, t_s + 1e-9, side="right")) - 1, 0)
        assert step == trial.step[j] and force == trial.force_steps_N[trial.step[j]]
    assert {force for _, _, force in seen} == set(trial.force_steps_N)


# ------------------------------------------------------------------- the cache
def _counting_writes(monkeypatch: pytest.MonkeyPatch) -> list[Path]:
    import graspstate.video as video

    calls: list[Path] = []
    real = video.write_mp4

    def write_mp4_spy(path, *args, **kwargs):
        calls.append(Path(path))
        return real(path, *args, **kwargs)

    monkeypatch.setattr(video, "write_mp4", write_mp4_spy)
    return calls


def test_force_rebuilds_an_up_to_date_composite(tmp_path: Path,
                                                monkeypatch: pytest.MonkeyPatch) -> None:
    trial = make_trial(tmp_path, "cup", "f", contact_step=1, deform_step=2, seed=6, n_steps=4,
                       camera=False)
    writes = _counting_writes(monkeypatch)
    write_composite(trial, tmp_path / "out", 600.0)
    write_composite(trial, tmp_path / "out", 600.0)
    assert len(writes) == 1                                   # reused
    write_composite(trial, tmp_path / "out", 600.0, force=True)
    assert len(writes) == 2                                   # `graspstate video --force`


def test_a_video_changed_since_its_sidecar_was_written_is_rebuilt(tmp_path: Path) -> None:
    trial = make_trial(tmp_path, "cup", "t1", contact_step=3, deform_step=8, seed=1)
    first = write_composite(trial, tmp_path / "out", 600.0)
    # another file in its place (copied over, or damaged since): the sidecar no longer
    # describes it
    first.video_path.write_bytes(trial.camera_path.read_bytes())
    again = write_composite(trial, tmp_path / "out", 600.0)
    assert file_sha256(again.video_path) == again.video_sha256 == first.video_sha256
    assert read_mp4(again.video_path)[0].shape[1:] == (again.layout.height, again.layout.width, 3)


def test_new_force_steps_rebuild_the_composite(tmp_path: Path) -> None:
    trial = make_trial(tmp_path, "cup", "steps", contact_step=1, deform_step=2, seed=2,
                       n_steps=4, camera=False)
    first = write_composite(trial, tmp_path / "out", 600.0)
    trial.force_steps_N = (0.05, 0.1, 0.15, 0.2)  # the header prints these
    again = write_composite(trial, tmp_path / "out", 600.0)
    assert again.force_steps_N == trial.force_steps_N != first.force_steps_N
    assert again.video_sha256 != first.video_sha256


def test_a_new_camera_video_rebuilds_the_composite(tmp_path: Path) -> None:
    trial = make_trial(tmp_path, "cup", "cam", contact_step=1, deform_step=2, seed=3,
                       n_steps=4, camera=False)
    cam_times = np.round(np.arange(0.0, trial.duration_s, 0.1), 3)
    trial.camera_path = _grey_camera(tmp_path / "cam.mp4", cam_times, lambda i: 40)
    first = write_composite(trial, tmp_path / "out", 600.0)
    _grey_camera(trial.camera_path, cam_times, lambda i: 200)  # same times, other pixels
    again = write_composite(trial, tmp_path / "out", 600.0)
    frames, _ = read_mp4(again.video_path)
    assert again.video_sha256 != first.video_sha256
    assert abs(_panel(frames[0], again.layout).mean() - 200) < 6


def test_a_sidecar_of_another_format_version_is_rebuilt_not_loaded(tmp_path: Path) -> None:
    import json

    trial = make_trial(tmp_path, "cup", "v", contact_step=1, deform_step=2, seed=8, n_steps=4,
                       camera=False)
    comp = write_composite(trial, tmp_path / "out", 600.0)
    meta = json.loads(comp.meta_path.read_text())
    meta["format_version"] = 0  # an older graspstate's sidecar next to the same video
    comp.meta_path.write_text(json.dumps(meta))
    again = write_composite(trial, tmp_path / "out", 600.0)
    assert json.loads(again.meta_path.read_text())["format_version"] == 1
    assert again.video_sha256 == file_sha256(again.video_path)


def test_a_json_file_that_is_not_a_sidecar_is_refused(tmp_path: Path) -> None:
    from graspstate.errors import InputError
    from graspstate.video import Composite

    trial = make_trial(tmp_path, "cup", "s", contact_step=1, deform_step=2, seed=9, n_steps=4,
                       camera=False)
    comp = write_composite(trial, tmp_path / "out", 600.0)
    other = tmp_path / "other.json"
    other.write_text(comp.meta_path.read_text().replace("graspstate-composite", "something"))
    with pytest.raises(InputError, match="not a composite sidecar"):
        Composite.load(other)

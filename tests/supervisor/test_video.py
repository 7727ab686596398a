from __future__ import annotations

import json
from pathlib import Path

import av
import cmocean
import numpy as np
import pytest

from graspstate.data.camera import read_frame_times, read_mp4
from graspstate.data.store import Dataset
from graspstate.errors import InputError
from graspstate.features import tactile_displacement
from graspstate.video import (
    HEADER_PX,
    RENDERER_VERSION,
    Composite,
    colorize,
    composite_dir,
    decode_colors,
    decode_heatmap,
    draw_composite,
    ensure_composites,
    format_mmss,
    header_text,
    make_layout,
    object_color_scale,
    read_frames_at,
    write_composite,
)

from .synthetic import make_trial


@pytest.mark.parametrize(("t", "decimals", "text"), [
    (0.0, 1, "00:00.0"), (3.44, 1, "00:03.4"), (59.96, 1, "01:00.0"), (75.25, 2, "01:15.25"),
    (600.0, 1, "10:00.0"), (1.2345, 3, "00:01.234"),
])
def test_format_mmss(t: float, decimals: int, text: str) -> None:
    assert format_mmss(t, decimals) == text


def test_format_mmss_rejects_negative() -> None:
    with pytest.raises(ValueError):
        format_mmss(-0.1)


def test_colorize_is_cmocean_thermal_and_decodes_back() -> None:
    values = np.linspace(0, 10.0, 57)
    rgb = colorize(values, 10.0)
    reference = (np.asarray(cmocean.cm.thermal(values / 10.0))[:, :3] * 255)
    assert np.abs(rgb.astype(float) - reference).max() <= 4.0  # 256-entry table
    assert np.abs(decode_colors(rgb) - values / 10.0).max() <= 1 / 255 + 1e-9
    assert np.array_equal(colorize(np.array([-5.0, 50.0]), 10.0), colorize(np.array([0, 10.]),
                                                                             10.0))


def test_layout_puts_heatmap_right_of_camera() -> None:
    lay = make_layout((96, 128))
    assert lay.camera == (0, 28, 128, 96)
    assert lay.fingers[0][0] > 128 and lay.fingers[1][0] > lay.fingers[0][0]
    assert lay.width % 2 == 0 and lay.height % 2 == 0
    assert make_layout(None).camera is None


def test_composite_frames_carry_camera_heatmap_and_overlay(tmp_path: Path) -> None:
    trial = make_trial(tmp_path, "cup", "t1", contact_step=3, deform_step=8, seed=1)
    vmax = object_color_scale([trial])
    comp = write_composite(trial, tmp_path / "out", vmax)
    with av.open(str(comp.video_path)) as c:
        stream = c.streams.video[0]
        assert stream.codec_context.name == "h264"
        assert stream.codec_context.pix_fmt == "yuv420p"
    frames, times = read_mp4(comp.video_path)
    cam_frames, cam_times = read_mp4(trial.camera_path)
    assert np.allclose(times, cam_times)                     # one composite frame per camera frame
    assert frames.shape[1:] == (comp.layout.height, comp.layout.width, 3)
    x0, y0, w, h = comp.layout.camera
    err = np.abs(frames[:, y0:y0 + h, x0:x0 + w].astype(float) - cam_frames.astype(float))
    assert err.mean() < 4.0                                   # the camera half is the camera
    disp = np.clip(tactile_displacement(trial)[:, :, :, 2], 0, None)
    for i in (0, 15, 30, len(times) - 1):
        j = max(int(np.searchsorted(trial.time_s, times[i] + 1e-9, side="right")) - 1, 0)
        expected = np.clip(disp[j] / vmax, 0, 1)
        assert np.abs(decode_heatmap(frames[i], comp.layout) - expected).max() < 0.05
    header = frames[:, :28]
    assert header.max() > 200                                 # white overlay text
    assert np.abs(header[10].astype(int) - header[40].astype(int)).sum() > 0  # it changes
    meta = json.loads(comp.meta_path.read_text())
    assert meta["format_version"] == 1 and meta["vmax"] == vmax


def test_composite_is_reused_until_an_input_changes(tmp_path: Path) -> None:
    trial = make_trial(tmp_path, "cup", "t1", contact_step=3, deform_step=8, seed=1)
    first = write_composite(trial, tmp_path / "out", 500.0)
    stamp = first.video_path.stat().st_mtime_ns
    again = write_composite(trial, tmp_path / "out", 500.0)
    assert again.video_path.stat().st_mtime_ns == stamp
    rescaled = write_composite(trial, tmp_path / "out", 600.0)
    assert rescaled.vmax == 600.0 and rescaled.video_sha256 != first.video_sha256
    trial.tactile = trial.tactile + 50.0
    trial.tactile[:, :, :, 2] += np.linspace(0, 90, trial.n_samples)[:, None, None]
    changed = write_composite(trial, tmp_path / "out", 600.0)
    assert changed.video_sha256 != rescaled.video_sha256


def test_trial_without_camera_gets_heatmap_only(tmp_path: Path) -> None:
    trial = make_trial(tmp_path, "cup", "t2", contact_step=3, deform_step=8, seed=2,
                       camera=False)
    comp = write_composite(trial, tmp_path / "out", 500.0)
    assert comp.layout.camera is None
    times = read_frame_times(comp.video_path)
    assert times[0] == 0.0 and times[-1] <= trial.duration_s + 1e-3
    assert np.allclose(np.diff(times), 1 / 15, atol=1.5e-3)


def test_one_colour_scale_per_object(template_ds: Path) -> None:
    ds = Dataset(template_ds)
    comps = ensure_composites(ds, "rice_ball")
    scales = {c.vmax for c in comps.values()}
    assert len(scales) == 1
    assert scales == {object_color_scale(list(ds.trials("rice_ball")))}
    assert all(c.meta_path.parent == composite_dir(ds, "rice_ball") for c in comps.values())
    assert Composite.load(next(iter(comps.values())).meta_path).layout.cell_px > 0


def test_large_camera_is_scaled_down_keeping_its_aspect(tmp_path: Path) -> None:
    from graspstate.data.camera import write_mp4
    from graspstate.video import MAX_CAMERA_HEIGHT_PX, camera_panel_size

    trial = make_trial(tmp_path, "cup", "big", contact_step=3, deform_step=8, seed=3,
                       camera=False)
    times = np.arange(0.0, trial.duration_s, 0.5)
    yy, xx = np.mgrid[0:720, 0:1280]
    frames = [np.stack([(xx // 5) % 256, (yy // 3) % 256, np.full_like(xx, 40 * i % 256)],
                       axis=-1).astype(np.uint8) for i in range(times.size)]
    trial.camera_path = write_mp4(tmp_path / "big.mp4", frames, times, fps=2)
    comp = write_composite(trial, tmp_path / "out", 500.0)
    assert camera_panel_size((720, 1280)) == (MAX_CAMERA_HEIGHT_PX, 640)
    x0, y0, w, h = comp.layout.camera
    assert (h, w) == (360, 640)
    out, _ = read_mp4(comp.video_path)
    small = np.asarray(frames[0][1::2, 1::2], dtype=float)
    assert np.abs(out[0, y0:y0 + h, x0:x0 + w].astype(float) - small).mean() < 8.0


def test_header_prints_the_force_with_three_significant_digits() -> None:
    assert [header_text(7, 1.25, 0, 3, f).rsplit("   ", 1)[1] for f in (0.05, 0.10, 0.15)] == [
        "0.05 N", "0.1 N", "0.15 N"]
    assert header_text(7, 1.25, 12, 14, 1.3) == "frame 0007   t 00:01.2   step 13/14   1.3 N"
    lay = make_layout(None)
    z = np.zeros((2, 16))

    def header(force: float) -> np.ndarray:
        return draw_composite(lay, None, z, 1.0, frame_index=0, t_s=0.0, step=1, n_steps=3,
                              force_step_N=force, units="raw_counts")[:HEADER_PX]

    assert np.abs(header(0.10).astype(int) - header(0.15).astype(int)).sum() > 0


def test_sidecar_records_the_force_steps_and_old_renderers_are_rebuilt(tmp_path: Path) -> None:
    trial = make_trial(tmp_path, "cup", "t1", contact_step=3, deform_step=8, seed=1)
    trial.force_steps_N = tuple(round(0.05 * (i + 1), 2) for i in range(14))
    comp = write_composite(trial, tmp_path / "out", 500.0)
    assert comp.force_steps_N == trial.force_steps_N
    meta = json.loads(comp.meta_path.read_text())
    meta["renderer_version"] = RENDERER_VERSION - 1
    comp.meta_path.write_text(json.dumps(meta))
    stamp = comp.video_path.stat().st_mtime_ns
    again = write_composite(trial, tmp_path / "out", 500.0)
    assert again.video_path.stat().st_mtime_ns != stamp
    assert json.loads(again.meta_path.read_text())["renderer_version"] == RENDERER_VERSION


def test_read_frames_at_returns_exactly_the_chosen_frames(tmp_path: Path) -> None:
    trial = make_trial(tmp_path, "cup", "t1", contact_step=3, deform_step=8, seed=1)
    frames, times = read_mp4(trial.camera_path)
    picked = read_frames_at(trial.camera_path, [0, 7, times.size - 1, 7])
    assert [t for t, _ in picked] == [times[0], times[7], times[-1], times[7]]
    for (_, f), i in zip(picked, [0, 7, times.size - 1, 7], strict=True):
        assert np.array_equal(f, frames[i])
    with pytest.raises(InputError, match="frame 999"):
        read_frames_at(trial.camera_path, [999])


# ------------------------------------------------------------ review: timeline and caching
def _camera(path: Path, times: np.ndarray, *, size: tuple[int, int] = (96, 128)) -> Path:
    """A camera MP4 whose frame ``i`` is a flat grey ``40 + 3 i`` (mod 200), at ``times``."""
    from graspstate.data.camera import write_mp4

    frames = [np.full((*size, 3), 40 + (3 * i) % 200, np.uint8) for i in range(times.size)]
    return write_mp4(path, frames, times, fps=10)


def _expected_heatmap(trial, t: float, vmax: float) -> np.ndarray:
    j = max(int(np.searchsorted(trial.time_s, t + 1e-9, side="right")) - 1, 0)
    return np.clip(np.clip(tactile_displacement(trial)[j, :, :, 2], 0, None) / vmax, 0, 1)


def test_composite_covers_the_trial_when_the_camera_starts_late_and_stops_early(
        tmp_path: Path) -> None:
    trial = make_trial(tmp_path, "cup", "late", contact_step=3, deform_step=8, seed=4,
                       camera=False)
    cam_times = np.round(np.arange(1.5, 3.0, 0.1), 3)          # the trial runs 0.05 .. 5.6 s
    trial.camera_path = _camera(tmp_path / "late.mp4", cam_times)
    comp = write_composite(trial, tmp_path / "out", 600.0)
    frames, times = read_mp4(comp.video_path)
    assert times[0] <= 0.1 and times[-1] >= trial.duration_s - 0.1   # the whole trial
    assert np.diff(times).max() <= 0.15                              # at the camera's rate
    assert set(np.round(cam_times, 3)) <= set(np.round(times, 3))     # every camera frame
    x0, y0, w, h = comp.layout.camera
    last_cam = read_mp4(trial.camera_path)[0][-1].astype(float)
    for i in np.flatnonzero(times > 3.0):                            # after the camera: no
        panel = frames[i, y0:y0 + h, x0:x0 + w].astype(float)       # stale camera frame,
        assert np.abs(panel - last_cam).mean() > 10.0
        assert np.abs(decode_heatmap(frames[i], comp.layout)         # but the live heatmap
                      - _expected_heatmap(trial, times[i], 600.0)).max() < 0.05
    assert comp.n_frames == times.size


def test_camera_frames_after_the_trial_are_left_out(tmp_path: Path) -> None:
    trial = make_trial(tmp_path, "cup", "long", contact_step=3, deform_step=8, seed=5,
                       camera=False)
    trial.camera_path = _camera(tmp_path / "long.mp4", np.round(np.arange(0.0, 7.5, 0.1), 3))
    comp = write_composite(trial, tmp_path / "out", 600.0)
    times = read_frame_times(comp.video_path)
    assert times[-1] <= trial.duration_s + 1e-3      # no header time past the trial's end
    assert times[-1] >= trial.duration_s - 0.1
    # a camera on another clock (no frame inside the trial) is an error, not a composite
    trial.camera_path = _camera(tmp_path / "epoch.mp4", 1000.0 + np.arange(10) * 0.1)
    with pytest.raises(InputError, match="clock"):
        write_composite(trial, tmp_path / "out2", 600.0)


def test_a_camera_gap_is_filled_with_heatmap_frames(tmp_path: Path) -> None:
    trial = make_trial(tmp_path, "cup", "gap", contact_step=3, deform_step=8, seed=6,
                       camera=False)
    cam_times = np.round(np.r_[np.arange(0.0, 1.0, 0.1), np.arange(3.0, 5.6, 0.1)], 3)
    trial.camera_path = _camera(tmp_path / "gap.mp4", cam_times)
    comp = write_composite(trial, tmp_path / "out", 600.0)
    frames, times = read_mp4(comp.video_path)
    assert np.diff(times).max() <= 0.15
    x0, y0, w, h = comp.layout.camera
    held = read_mp4(trial.camera_path)[0][9].astype(float)     # the frame at 0.9 s
    inside = np.flatnonzero((times > 1.0) & (times < 3.0))
    assert inside.size >= 15
    for i in inside:
        assert np.abs(frames[i, y0:y0 + h, x0:x0 + w].astype(float) - held).mean() < 4.0
        assert np.abs(decode_heatmap(frames[i], comp.layout)
                      - _expected_heatmap(trial, times[i], 600.0)).max() < 0.05


def _write_us_camera(path: Path, times: np.ndarray) -> Path:
    """A camera MP4 on a microsecond clock (time base 1/1e6), as some recorders write."""
    from fractions import Fraction

    tb = Fraction(1, 1_000_000)
    with av.open(str(path), mode="w", format="mp4") as c:
        s = c.add_stream("libx264", rate=10)
        s.width, s.height, s.pix_fmt = 128, 96, "yuv420p"
        s.time_base = tb
        s.codec_context.time_base = tb
        for i, t in enumerate(times):
            vf = av.VideoFrame.from_ndarray(np.full((96, 128, 3), 60 + i, np.uint8),
                                            format="rgb24")
            vf.pts, vf.time_base = round(t * 1_000_000), tb
            for p in s.encode(vf):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    return path


def test_header_time_is_the_time_the_video_carries(tmp_path: Path,
                                                   monkeypatch: pytest.MonkeyPatch) -> None:
    import graspstate.video as video

    trial = make_trial(tmp_path, "cup", "us", contact_step=1, deform_step=2, seed=7,
                       n_steps=4, camera=False)
    cam_times = np.r_[0.1, 0.2496 + 0.1 * np.arange(13)]  # 0.2496 s is 0.250 s in the MP4
    trial.camera_path = _write_us_camera(tmp_path / "us.mp4", cam_times)
    assert np.allclose(read_frame_times(trial.camera_path), cam_times, atol=1e-6)
    shown: list[float] = []
    real = video.header_text

    def spy(frame_index: int, t_s: float, *args: object) -> str:
        shown.append(t_s)
        return real(frame_index, t_s, *args)

    monkeypatch.setattr(video, "header_text", spy)
    comp = write_composite(trial, tmp_path / "out", 600.0)
    times = read_frame_times(comp.video_path)
    assert len(shown) == times.size
    # what the header prints is what a reader of the MP4's timestamps prints (openai backend)
    assert [format_mmss(t) for t in shown] == [format_mmss(float(t)) for t in times]


def test_concurrent_builds_leave_a_sidecar_that_matches_its_video(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import threading

    import graspstate.video as video

    trial = make_trial(tmp_path, "cup", "race", contact_step=1, deform_step=2, seed=8,
                       n_steps=4, camera=False)
    out = tmp_path / "out"
    errors: list[BaseException] = []

    def other() -> None:  # a second process, with another colour scale (a trial was added)
        try:
            write_composite(trial, out, 1800.0)
        except BaseException as exc:
            errors.append(exc)

    b = threading.Thread(target=other)
    real = video.write_mp4
    calls = []

    def write_mp4(*args: object, **kwargs: object) -> Path:
        path = real(*args, **kwargs)
        calls.append(path)
        if len(calls) == 1:          # the first writer is slow: the other runs meanwhile
            b.start()
            b.join(timeout=0.5)
        return path

    monkeypatch.setattr(video, "write_mp4", write_mp4)
    write_composite(trial, out, 600.0)
    b.join()
    assert not errors
    meta = json.loads((out / "race.json").read_text())
    frames, times = read_mp4(out / "race.mp4")
    assert meta["video_sha256"] == video.file_sha256(out / "race.mp4")
    got = decode_heatmap(frames[-1], Composite.load(out / "race.json").layout)
    assert np.abs(got - _expected_heatmap(trial, times[-1], meta["vmax"])).max() < 0.05


def _sheet_trial(tmp_path: Path, cam_times: np.ndarray):
    trial = make_trial(tmp_path, "cup", "sheet", contact_step=3, deform_step=8, seed=9,
                       camera=False)
    trial.camera_path = _camera(tmp_path / "sheet.mp4", cam_times)
    return trial


def test_contact_sheet_keeps_only_its_key_frames_in_memory(tmp_path: Path) -> None:
    import tracemalloc

    from graspstate.sim.contact_sheet import key_frames

    trial = _sheet_trial(tmp_path, np.round(np.arange(0.0, 5.6, 0.02), 3))  # 280 frames
    tracemalloc.start()
    try:
        picked = key_frames(trial)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert [t for t, _ in picked] == [0.5, 1.26, 3.26, 5.58]
    assert peak < 3e6            # 4 frames of 37 kB, not all 280 (10 MB): long trials fit


def test_contact_sheet_titles_the_force_in_effect_at_the_frame(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import graspstate.sim.contact_sheet as sheet
    from graspstate.data.trial import Annotation

    trial = _sheet_trial(tmp_path, np.round(0.02 + np.arange(0.0, 5.5, 0.1), 3))
    trial.force_steps_N = tuple(round(0.05 * (k + 1), 2) for k in range(14))
    # grasp marked at 1.21 s: first frame 1.22 s, after step 2's last sample (1.20 s) and
    # before step 3's first (1.25 s), so the force in effect is step 2's, 0.15 N
    trial.annotations = [Annotation(1.21, 3.25, "human", "test")]
    figures = []
    monkeypatch.setattr(sheet, "atomic_write_png",
                        lambda path, fig, **kw: figures.append(fig) or Path(path))
    sheet.write_contact_sheet([trial], tmp_path / "sheet.png")
    titles = [ax.get_title() for ax in figures[0].axes]
    assert titles[1] == "at grasp: t=1.22 s, 0.15 N"
    assert titles[0] == "before grasp: t=0.52 s, 0.1 N"


def test_an_annotation_does_not_rebuild_composites(ds: Dataset) -> None:
    from graspstate.data.trial import Annotation

    before = {tid: c.video_path.stat().st_mtime_ns
              for tid, c in ensure_composites(ds, "rice_ball").items()}
    ds.add_annotation("rice_ball", "new_4", Annotation(1.0, 3.0, "supervisor:x:y", "test"))
    after = {tid: c.video_path.stat().st_mtime_ns
             for tid, c in ensure_composites(ds, "rice_ball").items()}
    assert after == before


def _spoil(camera: Path, how: str) -> None:
    """Cut the file in half (`head -c`), or garble one packet in its middle (the file's
    structure stays whole, the decoder rejects the packet)."""
    data = bytearray(camera.read_bytes())
    if how == "cut off":
        camera.write_bytes(bytes(data[:len(data) // 2]))
        return
    with av.open(str(camera)) as container:
        packets = [p.pos for p in container.demux(video=0) if p.size]
    pos = packets[len(packets) // 2]
    data[pos:pos + 4] = b"\xff\xff\xff\xff"
    camera.write_bytes(bytes(data))


@pytest.mark.parametrize("how", ["cut off", "damaged"])
def test_video_and_contact_sheet_name_a_spoilt_camera(tmp_path: Path, how: str,
                                                      capsys: pytest.CaptureFixture[str]
                                                      ) -> None:
    """A camera.mp4 spoilt in a dataset (cut off by `head -c` before an import that took it,
    or damaged since) made `graspstate video` and `contact-sheet` end in a traceback
    (av.error.InvalidDataError from avcodec_send_packet); now exit 2 with one line naming
    the file, and nothing written."""
    from graspstate.cli import main

    ds = Dataset.create(tmp_path / "ds")
    ds.add_trials([make_trial(tmp_path, "rice_ball", "trial_01", contact_step=3,
                              deform_step=8, seed=5)])
    camera = ds.load("rice_ball", "trial_01").camera_path
    assert camera is not None
    _spoil(camera, how)
    capsys.readouterr()
    assert main(["video", str(ds.root), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {camera}: ") and err.count("\n") == 1
    assert not list(composite_dir(ds, "rice_ball").glob("*.mp4"))
    png = tmp_path / "sheet.png"
    assert main(["contact-sheet", "--dataset", str(ds.root), "--out", str(png), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {camera}: ") and err.count("\n") == 1
    assert not png.exists()

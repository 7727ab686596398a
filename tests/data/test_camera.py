import hashlib

import numpy as np
import pytest

from graspstate.data.camera import read_frame_times, read_mp4, write_mp4
from graspstate.errors import InputError


def _frames(n=12, seed=0):
    """A smooth scene (what a camera sees) drifting sideways, with a little sensor noise."""
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[0:48, 0:64]
    base = np.stack([xx * 4, yy * 5, (xx + yy) * 2], axis=-1).astype(float)
    return [np.clip(np.roll(base, k, axis=1) + rng.normal(0, 2, base.shape), 0, 255)
            .astype(np.uint8) for k in range(n)]


def test_frame_times_survive_at_millisecond_resolution(tmp_path):
    times = 0.0123 + np.arange(12) / 15.0
    path = write_mp4(tmp_path / "a.mp4", _frames(), times)
    frames, got = read_mp4(path)
    assert frames.shape == (12, 48, 64, 3)
    np.testing.assert_allclose(got, np.round(times, 3), atol=1e-12)
    np.testing.assert_allclose(read_frame_times(path), np.round(times, 3), atol=1e-12)
    data = path.read_bytes()  # faststart: the index precedes the media data (browser playback)
    assert 0 < data.find(b"moov") < data.find(b"mdat")
    # lossy codec, but close to the input
    assert np.abs(frames.astype(int) - np.stack(_frames()).astype(int)).mean() < 20


def test_identical_frames_encode_to_identical_bytes(tmp_path):
    digests = set()
    for i in range(4):
        # leave freed, non-zero memory behind: the encoder once read such leftovers
        junk = [np.random.default_rng(i).integers(0, 255, 3_000_000, dtype=np.uint8)
                for _ in range(3)]
        del junk
        p = write_mp4(tmp_path / f"{i}.mp4", _frames(seed=1), np.arange(12) / 10)
        digests.add(hashlib.sha256(p.read_bytes()).hexdigest())
    assert len(digests) == 1


def test_bad_frames_and_times_are_refused_without_a_file(tmp_path):
    with pytest.raises(ValueError, match="increase"):
        write_mp4(tmp_path / "t.mp4", _frames(3), [0.0, 0.0005, 0.1])
    with pytest.raises(ValueError, match="RGB"):
        write_mp4(tmp_path / "t.mp4", [np.zeros((8, 8))], [0.0])
    assert not list(tmp_path.iterdir())
    (tmp_path / "junk.mp4").write_bytes(b"not a video")
    with pytest.raises(InputError, match=r"junk\.mp4"):
        read_mp4(tmp_path / "junk.mp4")


def _audio_only_mp4(path):
    import av

    with av.open(str(path), "w", format="mp4") as container:
        stream = container.add_stream("aac", rate=8000)
        frame = av.AudioFrame.from_ndarray(np.zeros((1, 1024), np.float32), format="fltp",
                                           layout="mono")
        frame.sample_rate = 8000
        for packet in [*stream.encode(frame), *stream.encode()]:
            container.mux(packet)
    return path


def test_frame_times_of_a_file_without_video_name_the_file(tmp_path):
    """read_mp4 said 'no video stream'; read_frame_times (the OpenAI backend's) raised a bare
    IndexError for the same audio-only camera.mp4."""
    path = _audio_only_mp4(tmp_path / "camera.mp4")
    with pytest.raises(InputError, match="no video stream") as exc:
        read_frame_times(path)
    assert exc.value.file == str(path)


def test_the_stream_says_how_its_colours_were_encoded(tmp_path):
    """Untagged, a player or a VLM front end guesses the YUV matrix (often BT.709, which
    shifts every colour of the heatmap); the stream now names what the RGB conversion did:
    BT.601 matrix, limited range, sRGB primaries and transfer."""
    import av

    rng = np.random.default_rng(3)
    # 16-pixel blocks of one colour each (like heatmap cells), which yuv420p keeps
    blocks = rng.integers(0, 256, (2, 2, 3, 3), dtype=np.uint8)
    frames = [np.kron(b, np.ones((16, 16, 1), dtype=np.uint8)) for b in blocks]
    path = write_mp4(tmp_path / "c.mp4", frames, [0.0, 0.1])
    with av.open(str(path)) as container:
        cc = container.streams.video[0].codec_context
        assert (cc.colorspace, cc.color_range, cc.color_primaries, cc.color_trc) == (
            6, 1, 1, 13)  # AVCOL_SPC_SMPTE170M, AVCOL_RANGE_MPEG, AVCOL_PRI_BT709, sRGB
    # the package's own decoding is what it was: close to the frames written
    decoded = read_mp4(path)[0]
    assert np.abs(decoded.astype(int) - np.stack(frames)).mean() < 3


# ---------------------------------------------------------- cut-off and damaged files
def _packets(path):
    """(byte offset, size, is keyframe) of each video packet, in file order."""
    import av

    with av.open(str(path)) as container:
        return [(p.pos, p.size, p.is_keyframe) for p in container.demux(video=0) if p.size]


def _video(tmp_path, n=40, name="camera.mp4"):
    return write_mp4(tmp_path / name, _frames(n), np.arange(n) / 15.0)


def _decoders(path):
    """Every way the package decodes a video's pixels."""
    from graspstate.data.camera import decoded_frames, iter_frames

    def through_decoded_frames():
        with decoded_frames(path) as frames:
            for _ in frames:
                pass

    return [lambda: read_mp4(path), lambda: list(iter_frames(path)), through_decoded_frames]


@pytest.mark.parametrize("cut", ["inside the last packet", "inside a middle packet",
                                 "inside the first packet", "at a packet boundary"])
def test_a_cut_off_video_is_an_input_error_naming_it(tmp_path, cut):
    """`head -c 300000 camera.mp4` made a file whose frame times read fine (the index is at the
    front) and whose decoding raised av.error.InvalidDataError: import took it, `graspstate
    video` and `contact-sheet` crashed with a traceback. Now the frame times read the packets
    (a short one, or fewer than the index lists, is a cut-off file) and every decoding path
    names the file."""
    path = _video(tmp_path)
    packets = _packets(path)
    data = path.read_bytes()
    pos, size, _ = {"inside the last packet": packets[-1], "inside a middle packet":
                    packets[len(packets) // 2], "inside the first packet": packets[0],
                    "at a packet boundary": (packets[-1][0], 0, False)}[cut]
    path.write_bytes(data[:pos + size // 2])
    with pytest.raises(InputError, match="cut off") as exc:
        read_frame_times(path)
    assert exc.value.file == str(path)
    with pytest.raises(InputError, match="cut off"):
        read_frame_times(path, decode_check=False)  # the packets alone show it
    if size:  # a packet cut short: the decoder rejects it
        for decode in _decoders(path):
            with pytest.raises(InputError, match="cannot decode") as exc:
                decode()
            assert exc.value.file == str(path)


def _damage(path, packet):
    """Overwrite the packet's first NAL length with garbage: the file's structure is whole,
    the decoder rejects the packet."""
    pos = _packets(path)[packet][0]
    data = bytearray(path.read_bytes())
    data[pos:pos + 4] = b"\xff\xff\xff\xff"
    path.write_bytes(bytes(data))


@pytest.mark.parametrize("packet", [0, 20, -1])
def test_a_damaged_video_is_found_by_decoding(tmp_path, packet):
    path = _video(tmp_path)
    _damage(path, packet)
    with pytest.raises(InputError, match="cannot decode") as exc:
        read_frame_times(path)  # what the importer calls: decodes the file (one GOP here)
    assert exc.value.file == str(path)
    for decode in _decoders(path):
        with pytest.raises(InputError, match="cannot decode") as exc:
            decode()
        assert exc.value.file == str(path)
    assert read_frame_times(path, decode_check=False).size == 40  # the packets look whole


def _multi_gop_mp4(path, n=35, gop=10):
    import av

    with av.open(str(path), "w", format="mp4") as container:
        stream = container.add_stream("libx264", rate=15)
        stream.width, stream.height, stream.pix_fmt = 64, 48, "yuv420p"
        stream.options = {"g": str(gop), "keyint_min": str(gop), "sc_threshold": "0"}
        for i, arr in enumerate(_frames(n)):
            frame = av.VideoFrame.from_ndarray(arr, format="rgb24")
            frame.pts = i
            for p in stream.encode(frame):
                container.mux(p)
        for p in stream.encode():
            container.mux(p)
    return path


@pytest.mark.parametrize("packet", [0, -1])
def test_the_decode_check_reads_the_first_frame_and_the_last_keyframe_interval(tmp_path,
                                                                             packet):
    """A long video is not decoded whole: its first frame and its last keyframe interval
    (the last frame and the frames it depends on) are, and a failure there is named."""
    path = _multi_gop_mp4(tmp_path / "long.mp4")
    keys = [i for i, (_, _, key) in enumerate(_packets(path)) if key]
    assert len(keys) >= 3  # several keyframe intervals: the seek path is taken
    assert read_frame_times(path).size == 35
    _damage(path, packet)
    with pytest.raises(InputError, match="cannot decode") as exc:
        read_frame_times(path)
    assert exc.value.file == str(path)


@pytest.mark.parametrize("keep", ["half", "first packet and a bit"])
def test_csv_import_refuses_a_cut_off_camera(tmp_path, make_trial, capsys, keep):
    """`graspstate import csv` imported a camera.mp4 cut off by `head -c` (exit 0); the
    importer's camera check (read_frame_times) now finds it: exit 2, one line naming it,
    and no dataset written."""
    from graspstate.cli import main
    from graspstate.data.csv_io import export_trial

    src = tmp_path / "src"
    trial = make_trial(trial_id="trial_01", seed=1)
    cam_times = np.arange(0.0, float(trial.time_s[-1]), 1 / 15.0)
    trial.camera_path = write_mp4(tmp_path / "cam.mp4", _frames(len(cam_times)), cam_times)
    export_trial(trial, src)
    camera = src / trial.object / "trial_01" / "camera.mp4"
    data = camera.read_bytes()
    first = _packets(camera)[0]
    camera.write_bytes(data[:len(data) // 2] if keep == "half"
                       else data[:first[0] + first[1] + 100])
    capsys.readouterr()
    assert main(["import", "csv", str(src), "-d", str(tmp_path / "DS"), "-q"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {camera}: ") and "cut off" in err and err.count("\n") == 1
    assert not (tmp_path / "DS" / trial.object / "trial_01").exists()

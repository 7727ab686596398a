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

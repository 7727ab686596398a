"""Camera MP4 edges: frames of odd sizes (yuv420p needs even ones) are padded by their edge."""

import numpy as np
import pytest

from graspstate.data.camera import read_mp4, write_mp4


@pytest.mark.parametrize(("h", "w"), [(31, 46), (32, 45), (31, 45)])
def test_odd_sized_frames_are_padded_by_one_pixel_of_edge(tmp_path, h, w):
    yy, xx = np.mgrid[0:h, 0:w]
    frame = np.stack([xx * 5, yy * 7, np.full_like(xx, 120)], axis=-1).astype(np.uint8)
    frames, _ = read_mp4(write_mp4(tmp_path / "odd.mp4", [frame, frame], [0.0, 0.1]))
    expected = np.pad(frame, ((0, h % 2), (0, w % 2), (0, 0)), mode="edge")
    assert frames.shape[1:] == (h + h % 2, w + w % 2, 3)
    assert np.abs(frames[0].astype(float) - expected).mean() < 4.0

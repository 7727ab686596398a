"""ROS bag import at its boundaries: message decoding, topics-file limits, markers at a
sample's time, repeated stamps, how the last step is cut and which camera frames a ramp takes.

Bags are written with the ROS 1 writer of test_rosbag_segments (``BagWriter``)."""

from __future__ import annotations

from pathlib import Path
from types import SimpleNamespace as Msg
from typing import Any

import numpy as np
import pytest
from test_rosbag_segments import CAM, DT, PER_STEP, T0, BagWriter  # tests/data is on sys.path

from graspstate.data.camera import read_frame_times
from graspstate.data.rosbag import (
    FINAL_STEP_MAX_DURATION,
    TopicMap,
    decode_image,
    force_value,
    read_rosbag,
    step_index,
    xela_fingertips,
)
from graspstate.data.trial import DEFAULT_FORCE_STEPS_N
from graspstate.errors import InputError

MS = 1_000_000


def _topics(**over: Any) -> TopicMap:
    doc: dict[str, Any] = {"object": "cup", "tactile": "/xServTopic", "force": "/grip_force",
                           "steps": "/force_step"}
    doc.update(over)
    return TopicMap.from_json(doc)


def _last_step_samples(trial: Any) -> int:
    return int((trial.step == trial.step[-1]).sum())


# ------------------------------------------------------------------ message decoding
def _rgb(h: int, w: int) -> np.ndarray:
    return (np.arange(h * w * 3, dtype=np.uint16) * 7 % 251).astype(np.uint8).reshape(h, w, 3)


def test_a_bgra8_image_is_turned_into_rgb() -> None:
    rgb = _rgb(3, 5)
    bgra = np.concatenate([rgb[:, :, ::-1], np.full((3, 5, 1), 255, np.uint8)], axis=2)
    msg = Msg(encoding="bgra8", height=3, width=5, step=20, data=bgra.reshape(-1))
    np.testing.assert_array_equal(decode_image(msg, "sensor_msgs/msg/Image", where="b"), rgb)


def test_image_rows_padded_beyond_their_width_are_read_row_by_row() -> None:
    rgb = _rgb(4, 3)  # 9 bytes a row, stored in rows of step 12 (3 bytes of padding)
    rows = np.zeros((4, 12), np.uint8)
    rows[:, :9] = rgb.reshape(4, 9)
    rows[:, 9:] = 99
    msg = Msg(encoding="rgb8", height=4, width=3, step=12, data=rows.reshape(-1))
    np.testing.assert_array_equal(decode_image(msg, "sensor_msgs/msg/Image", where="b"), rgb)


def test_taxel_counts_of_zero_stay_zero_and_int16_negatives_wrap() -> None:
    def sensor(pos: int, x: int, y: int, z: int) -> Msg:
        return Msg(sensor_pos=pos, taxels=[Msg(x=x, y=y, z=z) for _ in range(16)])

    out = xela_fingertips(Msg(sensors=[sensor(2, 5, -1, 37000), sensor(1, 0, 0, -30000)]), 1, 2,
                          where="b")
    np.testing.assert_array_equal(out[0, 0], [0, 0, 65536 - 30000])  # left = sensor_pos 1
    np.testing.assert_array_equal(out[1, 0], [5, 65535, 37000])


def test_a_wrench_force_is_the_norm_of_all_three_components() -> None:
    msg = Msg(wrench=Msg(force=Msg(x=3.0, y=4.0, z=12.0)))
    assert force_value(msg, "geometry_msgs/msg/WrenchStamped", None, where="b") == 13.0
    assert force_value(msg, "geometry_msgs/msg/WrenchStamped", "norm", where="b") == 13.0
    assert force_value(msg, "geometry_msgs/msg/WrenchStamped", "wrench.force.z",
                       where="b") == 12.0


@pytest.mark.parametrize(("command", "expected"), [
    (0.07, None),   # 0.3 step below the first rung: off the ladder (not "between rungs")
    (0.0, None),
    (0.08, 0),      # within a quarter step of 0.1 N
    (1.43, None),   # 0.3 step above the last rung
    (1.38, 13),
])
def test_a_commanded_force_a_quarter_step_off_the_ladder_ends_it(command: float,
                                                                  expected: int | None) -> None:
    got = step_index(Msg(data=command), "std_msgs/msg/Float64", DEFAULT_FORCE_STEPS_N,
                     where="b")
    assert got == expected


def test_a_float_marker_off_the_ladder_ends_the_ramp_in_a_bag(tmp_path: Path) -> None:
    bag = tmp_path / "low.bag"
    w = BagWriter(bag, marker="std_msgs/msg/Float64")
    t = w.ramp(T0, float_markers=True)
    w.marker(t, 0.07)  # a "hold lightly" command below the ladder
    w.idle(t + DT, 20, force=0.4)
    w.close()
    (trial,) = read_rosbag(bag, _topics(final_step_max_duration=None))
    assert trial.n_samples == 4 * PER_STEP


# ------------------------------------------------------------------ the topics file
def test_topics_file_limits_are_inclusive_and_a_zero_scale_is_refused() -> None:
    topics = _topics(tactile={"topic": "/xServTopic", "left_sensor": 0, "right_sensor": 255})
    assert (topics.left_sensor, topics.right_sensor) == (0, 255)
    assert _topics(final_step_max_duration=1.0).final_step_max_duration == 1.0
    assert _topics(release_force_fraction=0).release_force_fraction == 0.0
    with pytest.raises(InputError, match=r"force\.scale=0: must be a finite non-zero number"):
        _topics(force={"topic": "/grip_force", "scale": 0})
    with pytest.raises(InputError, match=r"tactile\.left_sensor=256"):
        _topics(tactile={"topic": "/xServTopic", "left_sensor": 256})


# ------------------------------------------------------------------ steps and samples
def test_a_marker_at_a_samples_own_time_is_that_samples_step(tmp_path: Path) -> None:
    # "its step the newest marker at or before it": a marker stamped with the very time of
    # the step's first tactile sample applies to that sample
    bag = tmp_path / "same_time.bag"
    w = BagWriter(bag)
    t = T0
    for k in range(4):
        w.marker(t, k)
        for _ in range(PER_STEP):
            w.force(t - MS, 0.1 * (k + 1))
            w.tactile(t, 37000 + 300 * k)
            t += DT
    w.idle(t, 20)
    w.close()
    (trial,) = read_rosbag(bag, _topics())
    assert trial.extra["source"]["start_ns"] == T0
    np.testing.assert_array_equal(trial.step, np.repeat(np.arange(4), PER_STEP))


def test_a_repeated_tactile_stamp_is_read_once(tmp_path: Path) -> None:
    bag = tmp_path / "twice.bag"
    w = BagWriter(bag)
    t = T0
    for i in range(4 * PER_STEP):
        k = i // PER_STEP
        if i % PER_STEP == 0:
            w.marker(t - 5 * MS, k)
        w.force(t - MS, 0.1 * (k + 1))
        w.tactile(t, 37000 + 300 * k)
        if i == 15:
            w.tactile(t, 37000 + 300 * k)  # the same sample published twice
        t += DT
    w.idle(t, 20)
    w.close()
    (trial,) = read_rosbag(bag, _topics())
    assert trial.n_samples == 4 * PER_STEP
    assert np.all(np.diff(trial.time_s) > 0)


def test_a_marker_one_step_lower_starts_a_new_trial(tmp_path: Path) -> None:
    bag = tmp_path / "again.bag"
    w = BagWriter(bag)
    t = w.ramp(T0)  # steps 0 .. 3
    for k in (2, 3):  # the next ramp, logged from step 2: one below the last marker
        w.marker(t - 5 * MS, k)
        for _ in range(PER_STEP):
            w.force(t - MS, 0.1 * (k + 1))
            w.tactile(t, 37000)
            t += DT
    w.idle(t, 20)
    w.close()
    trials = read_rosbag(bag, _topics())
    assert [tr.n_steps for tr in trials] == [4, 2]
    assert trials[1].extra["source"]["first_step"] == 2
    assert trials[1].force_steps_N[0] == pytest.approx(0.3)


# ------------------------------------------------------------------ the last step's end
def _held_ramp(bag: Path, samples_per_step: list[int], held: int) -> Path:
    """Steps of the given sample counts; the last step's force stays up for ``held`` more."""
    w = BagWriter(bag)
    t = T0
    for k, n in enumerate(samples_per_step):
        w.marker(t - 5 * MS, k)
        for _ in range(n + (held if k == len(samples_per_step) - 1 else 0)):
            w.force(t - MS, 0.1 * (k + 1))
            w.tactile(t, 37000 + 300 * k)
            t += DT
    w.close()
    return bag


def test_the_last_step_is_cut_after_the_median_step_duration(tmp_path: Path) -> None:
    # steps of 10, 10 and 30 samples: the median step is 10 samples (the mean, 16.7)
    bag = _held_ramp(tmp_path / "uneven.bag", [10, 10, 30, 10], held=70)
    (trial,) = read_rosbag(bag, _topics())
    assert trial.extra["source"]["final_step_cut"]["rule"] == "final_step_max_duration"
    assert _last_step_samples(trial) == int(FINAL_STEP_MAX_DURATION * 10) + 1


def test_a_ramp_of_two_steps_gets_its_last_step_cut(tmp_path: Path) -> None:
    bag = _held_ramp(tmp_path / "two.bag", [PER_STEP, PER_STEP], held=70)
    (trial,) = read_rosbag(bag, _topics())
    assert trial.n_steps == 2
    assert _last_step_samples(trial) == int(FINAL_STEP_MAX_DURATION * PER_STEP) + 1


# ------------------------------------------------------------------ camera frames
def test_frames_received_before_the_ramp_but_stamped_inside_it_are_kept(tmp_path: Path) -> None:
    # header clock, camera stamps 100 ms after their receive time (within the tolerance):
    # two frames arrive before the ramp's first sample but are stamped inside it
    bag = tmp_path / "ahead.bag"
    w = BagWriter(bag, camera=True)
    w.image(T0 - 90 * MS, stamp_offset_ns=100 * MS)
    w.image(T0 - 65 * MS, stamp_offset_ns=100 * MS)
    w.idle(w.ramp(T0, camera_offset_ns=100 * MS), 20)
    w.close()
    (trial,) = read_rosbag(bag, _topics(time="header", camera=CAM), camera_dir=tmp_path / "out")
    times = read_frame_times(trial.camera_path)
    end_ms = (4 * PER_STEP - 1) * DT // MS
    ramp_frames = sum(1 for i in range(4 * PER_STEP) if i * DT // MS + 102 <= end_ms)
    assert times[:2].tolist() == pytest.approx([0.010, 0.035], abs=1e-9)
    assert times.size == 2 + ramp_frames


def test_a_frame_at_the_ramps_last_sample_is_kept(tmp_path: Path) -> None:
    bag = tmp_path / "edge.bag"
    w = BagWriter(bag, camera=True)
    t = T0
    for i in range(4 * PER_STEP):
        k = i // PER_STEP
        if i % PER_STEP == 0:
            w.marker(t - 5 * MS, k)
        w.force(t - MS, 0.1 * (k + 1))
        w.tactile(t, 37000 + 300 * k)
        w.image(t)  # a frame at each sample's time, the last at the ramp's end
        t += DT
    w.idle(t, 20)
    w.close()
    (trial,) = read_rosbag(bag, _topics(camera=CAM), camera_dir=tmp_path / "out")
    times = read_frame_times(trial.camera_path)
    assert times.size == 4 * PER_STEP
    assert times[-1] == pytest.approx(trial.duration_s, abs=1e-3)


def test_two_frames_within_one_millisecond_are_one_frame(tmp_path: Path) -> None:
    # a camera topic with two publishers (or a driver resending a frame): 0.4 ms apart
    bag = tmp_path / "dup.bag"
    w = BagWriter(bag, camera=True)
    w.image(T0 + 2 * MS + 400_000)
    w.idle(w.ramp(T0, camera_offset_ns=0), 20)
    w.close()
    (trial,) = read_rosbag(bag, _topics(camera=CAM), camera_dir=tmp_path / "out")
    times = read_frame_times(trial.camera_path)
    assert times.size == 4 * PER_STEP - 1  # as without the extra frame
    assert np.all(np.diff(times) > 0)
